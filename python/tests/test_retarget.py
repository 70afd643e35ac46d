"""Goals set while the robot runs (`Controller.set_goal`, `set_target`, `set_reference`,
`set_parameters`), for every controller kind: the cart-pole from `upright` to p = 1 after
1 s, the unicycle from `park` to (-1, 1.5, 0) after 4 s, each within 0.05 in every named
state; refused goals raise `ValueError` with `smpc`'s message and leave the goal as it was."""

import numpy as np
import pytest

import smooth_mpc

from conftest import cli_error

KINDS = ["ideal", "rti", "time-triggered", "smooth"]


def run(model, task, kind, goal, switch, seconds):
    # The time-triggered answer one sample late (m = 1): with the paper's m = 4 it loses the
    # unstable cart-pole with no goal change at all.
    extra = {"m": 1} if kind == "time-triggered" else {}
    ctrl = smooth_mpc.Controller(model, kind=kind, task=task, **extra)
    plant = smooth_mpc.Plant(model, task=task)
    dt = ctrl.sample_period
    for k in range(int(round(seconds / dt))):
        if k == int(round(switch / dt)):
            ctrl.set_goal(**goal)
        u = ctrl.step(k, k * dt, plant.state)
        plant.step(u)
        ctrl.prepare()
    return ctrl, plant.state


@pytest.mark.parametrize("kind", KINDS)
def test_the_cart_pole_reaches_a_goal_set_while_it_runs(kind):
    goal = {"p": 1.0, "theta": 0.0}
    ctrl, x = run("cart_pole", "upright", kind, goal, 1.0, 7.0)
    names = ctrl.state_names
    assert names == ["p", "theta", "v", "omega"] and ctrl.input_names == ["F"]
    for name, want in goal.items():
        assert abs(x[names.index(name)] - want) <= 0.05, (kind, name, x)


@pytest.mark.parametrize("kind", KINDS)
def test_the_unicycle_reaches_a_goal_set_while_it_runs(kind):
    goal = {"x": -1.0, "y": 1.5, "theta": 0.0}
    ctrl, x = run("unicycle", "park", kind, goal, 4.0, 14.0)
    for name, want in goal.items():
        assert abs(x[ctrl.state_names.index(name)] - want) <= 0.05, (kind, name, x)


def test_refused_goals_raise_the_cli_message_and_keep_the_goal(smpc, tmp_path):
    ctrl = smooth_mpc.Controller("cart_pole", kind="smooth", task="upright")
    expected = cli_error(
        smpc("simulate", "--model", "cart_pole", "--controller", "smooth", "--goal", "p=99,theta=0",
             "--out", tmp_path / "out", check=False)
    )
    with pytest.raises(ValueError) as e:
        ctrl.set_goal(p=99.0, theta=0.0)
    assert str(e.value) == expected
    with pytest.raises(ValueError, match="has no state `speed`"):
        ctrl.set_goal(speed=1.0)
    with pytest.raises(ValueError, match=r"`mass` is not an online parameter of model `cart_pole` \(online parameters: p_max\)"):
        ctrl.set_parameters(mass=1.0)
    with pytest.raises(ValueError, match=r"p_max = 5 lies outside its online range \[0.2, 2\]"):
        ctrl.set_parameters(p_max=5.0)
    with pytest.raises(ValueError, match="reference: "):
        ctrl.set_reference([0.0, 1.0], {"p": [0.0, 99.0]})
    with pytest.raises(ValueError, match=r"--target \[1.0\]: expected 2"):
        ctrl.set_target([1.0])
    # Still the upright task: it balances at p = 0.
    plant = smooth_mpc.Plant("cart_pole", task="upright")
    for k in range(60):
        plant.step(ctrl.step(k, k * ctrl.sample_period, plant.state))
        ctrl.prepare()
    assert abs(plant.state[0]) < 0.05 and abs(plant.state[1]) < 0.05, plant.state


def test_a_reference_set_while_it_runs_is_followed():
    ctrl = smooth_mpc.Controller("cart_pole", kind="ideal", task="upright")
    plant = smooth_mpc.Plant("cart_pole", task="upright")
    dt = ctrl.sample_period
    for k in range(int(round(6.0 / dt))):
        if k == 10:
            t0 = k * dt
            ctrl.set_reference([t0, t0 + 2.0], {"p": [0.0, 0.5], "theta": [0.0, 0.0]})
        plant.step(ctrl.step(k, k * dt, plant.state))
        ctrl.prepare()
    assert abs(plant.state[0] - 0.5) <= 0.05 and abs(plant.state[1]) <= 0.05, plant.state


@pytest.mark.parametrize("kind", ["ideal", "smooth"])
def test_simulate_takes_goal_at_as_smpc_does(kind):
    # `goal_at` is `--goal-at`: the new goal from a run time on, counted in `retargets`.
    r = smooth_mpc.simulate("unicycle", kind, task="park", goal_at={4.0: {"x": -1, "y": 1.5, "theta": 0}}, duration=12)
    assert r.summary["retargets"] == 1 and r.summary["retargets_refused"] == 0
    assert r.summary["task"] == "park"
    last = {c: r.data[-1, r.columns.index(c)] for c in ("x", "y", "theta")}
    for name, want in {"x": -1.0, "y": 1.5, "theta": 0.0}.items():
        assert abs(last[name] - want) <= 0.05, (kind, name, last)


def test_a_goal_at_outside_the_box_raises_value_error():
    with pytest.raises(ValueError, match=r"--goal-at 1: p = 99 lies outside its bounds"):
        smooth_mpc.simulate("cart_pole", "smooth", task="upright", goal_at={1: {"p": 99}})
    with pytest.raises(TypeError, match="goal_at"):
        smooth_mpc.simulate("cart_pole", "smooth", task="upright", goal_at=[1, {"p": 1}])


def test_online_parameters_move_a_soft_limit_in_a_run_and_in_a_controller(tmp_path):
    """The cart-pole's soft cart-position limit |p| <= p_max (an online parameter): held
    at 0.5 by `simulate(parameters=...)`, by a schedule file, and by
    `Controller.set_parameters` while it runs, the cart stays near it (its slack small)
    though the shuttle's reference goes to 1 m; without it the cart goes to 1 m."""
    free = smooth_mpc.simulate("cart_pole", "ideal", task="shuttle", duration=4.5)
    held = smooth_mpc.simulate("cart_pole", "ideal", task="shuttle", duration=4.5, parameters={"p_max": 0.5})
    table = tmp_path / "p_max.csv"
    table.write_text("t,p_max\n0,0.5\n")
    scheduled = smooth_mpc.simulate("cart_pole", "ideal", task="shuttle", duration=4.5, parameters=table)
    p_free, p_held = max(free["p"]), max(held["p"])
    print(f"cart_pole shuttle: max p {p_free:.3f} free, {p_held:.3f} with p_max = 0.5 (soft)")
    assert p_free > 0.95 and p_held < 0.52
    assert max(scheduled["p"]) == p_held
    assert held.summary["constraints"]["cart_right"]["kind"] == "soft"
    assert max(held["p_p_max"]) == 0.5
    ctrl = smooth_mpc.Controller("cart_pole", kind="ideal", task="shuttle")
    plant = smooth_mpc.Plant("cart_pole", task="shuttle")
    top = 0.0
    for k in range(90):
        if k == 10:
            ctrl.set_parameters(p_max=0.5)
        plant.step(ctrl.step(k, k * ctrl.sample_period, plant.state))
        top = max(top, plant.state[0])
    assert top < 0.52, top
