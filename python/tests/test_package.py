"""The `smooth_mpc` package against the `smpc` command line it wraps: models, check, a
controller stepped from Python, simulate, bad arguments and campaigns (local and on Ray).
"""

import json
import math
import pathlib
import time

import numpy as np
import pytest

import smooth_mpc
from conftest import assert_same_campaign, cli_error, read_csv


def test_models_match_the_cli_table(smpc):
    names = [m["name"] for m in smooth_mpc.models()]
    rows = [line.split() for line in smpc("models").stdout.splitlines()[1:] if line and not line.startswith(" ")]
    assert names == [r[0] for r in rows]
    for m, r in zip(smooth_mpc.models(), rows):
        assert (m["nx"], m["nu"], m["npos"], m["horizon"]) == tuple(int(v) for v in r[1:5])
        assert len(m["state_names"]) == m["nx"] and len(m["input_names"]) == m["nu"]
    assert "upright" in next(m for m in smooth_mpc.models() if m["name"] == "cart_pole")["tasks"]


@pytest.mark.parametrize("model", ["cart_pole", "three_link_planar"])
def test_check_is_the_cli_json(smpc, model):
    assert smooth_mpc.check(model, m=3) == json.loads(smpc("check", "--model", model, "--m", 3, "--json").stdout)


# Models of other shapes than the paper's arm: unstable (cart-pole), nonholonomic
# (unicycle), second order with gravity (torque arm); each with another controller.
LOOPS = [
    ("cart_pole", "smooth", dict(task="upright", disturbance="uniform", seed=3), 3.0),
    ("unicycle", "rti", dict(task="park", disturbance="uniform", seed=5), 2.0),
    ("torque_arm", "ideal", dict(task="hold_tip", disturbance="sinusoid", seed=1), 1.0),
    ("unicycle", "time-triggered", dict(task="park"), 1.0),
]


def flags(kw):
    out = []
    for k, v in kw.items():
        out += [f"--{k}", v]
    return out


@pytest.mark.parametrize("model,kind,kw,duration", LOOPS)
def test_a_controller_stepped_from_python_gives_the_cli_trajectory(smpc, tmp_path, model, kind, kw, duration):
    task = {k: v for k, v in kw.items() if k == "task"}
    ctrl = smooth_mpc.Controller(model, kind=kind, **task)
    plant = smooth_mpc.Plant(model, **kw)
    dt = ctrl.sample_period
    samples = round(duration / dt)
    xs, us = [], []
    for k in range(samples + 1):
        x = plant.state
        xs.append(x)
        if k == samples:
            break
        u = ctrl.step(k, k * dt, x)
        us.append(u)
        plant.step(u)
        ctrl.prepare()
    smpc("simulate", "--model", model, "--controller", kind, "--duration", duration, *flags(kw), "--out", tmp_path)
    header, rows = read_csv(tmp_path / "trajectory.csv")
    info = next(m for m in smooth_mpc.models() if m["name"] == model)
    xi = [header.index(n) for n in info["state_names"]]
    ui = [header.index(n) for n in info["input_names"]]
    cli_x = np.array([[float(r[i]) for i in xi] for r in rows])
    cli_u = np.array([[float(r[i]) for i in ui] for r in rows[:-1]])
    dx = np.max(np.abs(np.array(xs) - cli_x))
    du = np.max(np.abs(np.array(us) - cli_u))
    print(f"{model} {kind}: {samples} samples, max |x_py - x_cli| = {dx:.3e}, max |u_py - u_cli| = {du:.3e}")
    assert dx <= 1e-12 and du <= 1e-12
    st = ctrl.stats
    assert st["steps"] == samples and st["solves"] >= 1 and len(st["step_times_s"]) == samples
    assert st["fallbacks"] == sum(f["count"] for f in st["failures"])


def test_simulate_is_smpc_simulate(smpc, tmp_path):
    kw = dict(task="swing_up", disturbance="uniform", seed=2, duration=2.0)
    r = smooth_mpc.simulate("cart_pole", "smooth", out=tmp_path / "py", **kw)
    smpc("simulate", "--model", "cart_pole", "--controller", "smooth", *flags(kw), "--out", tmp_path / "cli")
    header, rows = read_csv(tmp_path / "cli" / "trajectory.csv")
    assert r.columns == header
    t = header.index("solve_time_s")
    cli = np.array([[float(c) if c else np.nan for c in row] for row in rows])
    keep = [i for i in range(len(header)) if i != t]
    assert np.array_equal(r.data[:, keep], cli[:, keep])
    # The solve times differ between two executions; where a solve ended does not.
    assert np.array_equal(np.isnan(r.data[:, t]), np.isnan(cli[:, t]))
    cli_summary = json.loads((tmp_path / "cli" / "summary.json").read_text())
    for key in ("total_cost", "final_error", "max_state_violation", "solves", "fallbacks", "guarantee"):
        assert r.summary[key] == cli_summary[key], key
    # out= wrote the same files.
    assert (tmp_path / "py" / "summary.json").exists() and (tmp_path / "py" / "trajectory.png").exists()
    assert r.x.shape == (len(rows), 4) and r.u.shape == (len(rows), 1) and not r.u[-1].any()
    df = r.to_pandas()
    assert list(df.columns) == header and len(df) == len(rows)
    assert df["theta"].to_numpy()[0] == r["theta"][0]


def test_a_reference_array_is_the_reference_file(tmp_path):
    t = np.linspace(0.0, 2.0, 21)
    table = np.column_stack([t, 1.5 + 0.2 * np.cos(t), 5.5 + 0.2 * np.sin(t)])
    path = tmp_path / "ref.csv"
    path.write_text("t,endpoint_x,endpoint_y\n" + "".join(f"{float(a)!r},{float(b)!r},{float(c)!r}\n" for a, b, c in table))
    a = smooth_mpc.simulate("three_link_planar", "rti", reference=table, duration=1.0)
    b = smooth_mpc.simulate("three_link_planar", "rti", reference=str(path), duration=1.0)
    # The wall-clock columns: the feedback's solve time and RTI's preparation time.
    s = [a.columns.index("solve_time_s"), a.columns.index("preparation_time_s")]
    assert np.array_equal(np.delete(a.data, s, axis=1), np.delete(b.data, s, axis=1))
    with pytest.raises(ValueError, match="reference: 2 columns"):
        smooth_mpc.Controller("three_link_planar", reference=table[:, :2])


# (Python keyword arguments, the same smpc flags): each must raise ValueError with smpc's message.
BAD = [
    (dict(model="cart_pole", controller="smooth", eta=-1.0), ["--model", "cart_pole", "--controller", "smooth", "--eta=-1.0"]),
    (dict(model="cart_pole", controller="foo"), ["--model", "cart_pole", "--controller", "foo"]),
    (dict(model="no_such_robot", controller="smooth"), ["--model", "no_such_robot", "--controller", "smooth"]),
    (dict(model="unicycle", controller="ideal", goal={"x": 1.0, "speed": 2.0}), ["--model", "unicycle", "--controller", "ideal", "--goal", "x=1.0,speed=2.0"]),
    (dict(model="three_link_planar", controller="smooth", target=[9.0, 9.0]), ["--model", "three_link_planar", "--controller", "smooth", "--target", "9.0,9.0"]),
    (dict(model="cart_pole", controller="smooth", m=40, horizon=10), ["--model", "cart_pole", "--controller", "smooth", "--delay-steps", "40", "--horizon", "10"]),
    (dict(model="cart_pole", controller="smooth", task="moonwalk"), ["--model", "cart_pole", "--controller", "smooth", "--task", "moonwalk"]),
]


@pytest.mark.parametrize("kw,cli", BAD)
def test_bad_arguments_raise_value_error_with_the_cli_message(smpc, tmp_path, kw, cli):
    expected = cli_error(smpc("simulate", *cli, "--out", tmp_path / "out", check=False))
    kw = dict(kw)
    model, controller = kw.pop("model"), kw.pop("controller")
    with pytest.raises(ValueError) as e:
        smooth_mpc.simulate(model, controller, **kw)
    assert str(e.value) == expected
    if controller != "foo":
        with pytest.raises(ValueError) as e:
            smooth_mpc.Controller(model, kind=controller, **kw)
        assert str(e.value) == expected
    assert not (tmp_path / "out").exists()


def test_a_bad_state_or_measurement_is_refused_or_replaced():
    ctrl = smooth_mpc.Controller("cart_pole", kind="smooth", task="upright")
    with pytest.raises(ValueError, match=r"x has 3 values; expected 4 \(p, theta, v, omega\)"):
        ctrl.step(0, 0.0, [0.0, 0.1, 0.0])
    with pytest.raises(TypeError):
        ctrl.step(0, 0.0, "abcd")
    plant = smooth_mpc.Plant("cart_pole", task="upright")
    u = ctrl.step(0, 0.0, plant.state)
    plant.step(u)
    # A NaN measurement never reaches the solver: the model's prediction does, counted.
    u = ctrl.step(1, ctrl.sample_period, [math.nan, 0.0, 0.0, 0.0])
    assert np.all(np.isfinite(u))
    assert ctrl.stats["bad_measurements"] == 1
    p = ctrl.prediction
    assert p is not None and p["radius"] > 0 and p["x_hat"].shape == (4,)
    assert ctrl.guarantee["tube"] in ("certified", "first-order")
    # An injected failure is counted as a fallback of its kind.
    ctrl.inject_solve_failure()
    for k in range(2, 12):
        ctrl.step(k, k * ctrl.sample_period, plant.step(u))
    assert ctrl.stats["fallbacks"] >= 1
    assert any(f["kind"] == "injected failure" for f in ctrl.stats["failures"])
    assert smooth_mpc.Controller("cart_pole", kind="ideal", task="upright").prediction is None
    # A plant disturbed beyond the declared bound voids the guarantee, as summary.json says.
    declared = next(m for m in smooth_mpc.models() if m["name"] == "cart_pole")["disturbance_bound"]
    g = smooth_mpc.Controller("cart_pole", kind="smooth", task="upright", eta=2 * declared).guarantee
    assert g["disturbance_exceeds_design"] and not g["holds"]
    s = smooth_mpc.simulate("cart_pole", "smooth", task="upright", eta=2 * declared, duration=0.5)
    # (A tightening capped during the run is known only after it.)
    assert {k: v for k, v in s.summary["guarantee"].items() if k != "tightening_capped"} == {
        k: v for k, v in g.items() if k != "tightening_capped"
    }


CAMPAIGN = ["--model", "cart_pole", "--task", "upright", "--controllers", "smooth,rti", "--runs", "12",
            "--duration", "1.5", "--disturbance", "uniform"]


def test_python_shards_merge_into_the_cli_campaign(smpc, tmp_path):
    smpc("campaign", *CAMPAIGN, "--jobs", "2", "--out", tmp_path / "cli")
    kw = dict(task="upright", controllers=["smooth", "rti"], runs=12, duration=1.5, disturbance="uniform")
    parts = [smooth_mpc.campaign("cart_pole", shard=(i, 3), jobs=1, out=tmp_path / f"s{i}", **kw) for i in (1, 2, 3)]
    assert sum(p.ran for p in parts) == 24
    merged = smooth_mpc.merge([p.out for p in parts], tmp_path / "merged")
    assert merged["spec"]["runs"] == 12
    assert_same_campaign(tmp_path / "cli", tmp_path / "merged")
    with pytest.raises(ValueError) as e:
        smooth_mpc.campaign("cart_pole", runs=0, out=tmp_path / "bad")
    assert str(e.value) == cli_error(smpc("campaign", "--model", "cart_pole", "--runs", "0", "--out", tmp_path / "bad", check=False))


def test_a_campaign_on_a_local_ray_instance_is_the_local_campaign(smpc, tmp_path):
    from smooth_mpc.campaign import run_on_ray

    smpc("campaign", *CAMPAIGN, "--jobs", "2", "--out", tmp_path / "local")
    r = run_on_ray([*CAMPAIGN, "--out", str(tmp_path / "ray")], num_cpus=2, shards=5)
    assert r.ran == 24 and r.threads == 2
    assert_same_campaign(tmp_path / "local", tmp_path / "ray")
    assert not (tmp_path / "ray.ray-shards").exists()
    # A bad flag comes back from the shard with smpc's message.
    with pytest.raises(ValueError, match="--eta -2 must be a finite number >= 0"):
        run_on_ray([*CAMPAIGN, "--eta=-2", "--out", str(tmp_path / "bad")], num_cpus=2, shards=2)
    with pytest.raises(ValueError, match="--shard: set by the Ray backend"):
        run_on_ray([*CAMPAIGN, "--shard", "1/2", "--out", str(tmp_path / "bad")], num_cpus=2)


def test_smpc_campaign_backend_ray_is_the_local_campaign(smpc, tmp_path):
    smpc("campaign", *CAMPAIGN, "--jobs", "2", "--out", tmp_path / "local")
    p = smpc("campaign", *CAMPAIGN, "--backend", "ray", "--out", tmp_path / "ray")
    assert "24 runs in" in p.stdout and "on Ray" in p.stdout
    assert "shard 1/" in p.stderr
    assert_same_campaign(tmp_path / "local", tmp_path / "ray")
    bad = smpc("campaign", *CAMPAIGN, "--address", "127.0.0.1:1", "--out", tmp_path / "bad", check=False)
    assert cli_error(bad) == "--address is the Ray backend's: give --backend ray"


def test_solves_release_the_gil():
    """Another Python thread runs while a run is inside Rust: with the GIL held it could not
    wake once until the call returned."""
    import threading

    ticks, stop = [], threading.Event()

    def tick():
        while not stop.is_set():
            ticks.append(time.perf_counter())
            time.sleep(0.001)

    th = threading.Thread(target=tick)
    th.start()
    try:
        t0 = time.perf_counter()
        # (30 s of the track, its end held: ~0.6 s of solves here since OCP 1's SQP
        # converges in 3-5 iterations; 4 s took 0.12 s, too short to tell.)
        smooth_mpc.simulate("three_link_planar", "ideal", task="track", duration=30.0)
        t1 = time.perf_counter()
    finally:
        stop.set()
        th.join()
    assert t1 - t0 > 0.2, f"the run took {t1 - t0:.3f} s: too short to tell"
    inside = [t for t in ticks if t0 + 0.05 < t < t1 - 0.05]
    assert len(inside) >= 10, f"{len(inside)} wake-ups of the other thread in a {t1 - t0:.2f} s call"
