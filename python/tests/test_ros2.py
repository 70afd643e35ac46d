"""`smpc ros2` against an independent DDS (issue 39): the plant of `plants/ros2/` (Eclipse
Cyclone DDS's Python binding, not the node's RustDDS) integrates the model on the wall
clock and closes the loop with the node. Both run in a private network namespace whose
loopback carries multicast, so no DDS traffic leaves this machine (`unshare -n`: root or a
user namespace is needed; where neither is allowed the test fails and says so — it is
never skipped)."""

import csv
import json
import os
import shutil
import subprocess
import textwrap
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[2]


def _smpc() -> str:
    """The `smpc` with `ros2` (`cargo xtask test` passes the test profile's, built with the
    default features; its release `smpc` is the wheel's, without them)."""
    return os.environ.get("SMPC_ROS2_BIN") or os.environ.get("SMPC_BIN", str(ROOT / "target" / "release" / "smpc"))


def _python() -> str:
    return os.environ.get("SMPC_PYTHON", str(ROOT / ".venv" / "bin" / "python"))


def _netns_or_fail():
    if shutil.which("unshare") is None or shutil.which("ip") is None:
        pytest.fail("the ROS 2 tests need `unshare` (util-linux) and `ip` (iproute2) for a private network namespace")
    probe = subprocess.run(["unshare", "-n", "true"], capture_output=True, text=True)
    if probe.returncode != 0:
        pytest.fail(
            "cannot make a private network namespace (`unshare -n`: "
            f"{probe.stderr.strip()}); the ROS 2 tests must keep DDS traffic on this machine and do not run elsewhere"
        )


# The plants run at twice real time (the node's default timeouts follow `--time-scale`):
# the same samples, in half the wall time.
TIME_SCALE = 2.0


def loop(tmp_path, node_args, plant_args, node_timeout=90):
    """Runs `smpc ros2 NODE_ARGS` and `python -m plants.ros2 PLANT_ARGS` in one private
    network namespace; returns (node exit code, node stderr+stdout, plant report, plant log)."""
    _netns_or_fail()
    out = tmp_path / "node"
    report = tmp_path / "plant.json"
    node = " ".join([_smpc(), "ros2", *node_args, f"--time-scale={TIME_SCALE}", "--startup-timeout=20", f"--out={out}"])
    plant = " ".join([_python(), "-m", "plants.ros2", *plant_args, f"--time-scale={TIME_SCALE}", f"--out={report}"])
    script = textwrap.dedent(f"""
        set -u
        ip link set lo up && ip link set lo multicast on && ip route add 224.0.0.0/4 dev lo
        {node} > {tmp_path}/node.log 2>&1 &
        NODE=$!
        {plant} > {tmp_path}/plant.log 2>&1
        echo $? > {tmp_path}/plant.rc
        wait $NODE
        echo $? > {tmp_path}/node.rc
    """)
    # (`-m plants.ros2` from the project's root: the installed `smooth_mpc`, the plant's package.)
    subprocess.run(["unshare", "-n", "bash", "-c", script], cwd=ROOT, timeout=node_timeout, check=True)
    node_log = (tmp_path / "node.log").read_text()
    plant_log = (tmp_path / "plant.log").read_text()
    rc = int((tmp_path / "node.rc").read_text())
    data = json.loads(report.read_text()) if report.exists() else None
    return rc, node_log, data, plant_log, out


def simulate(tmp_path, args):
    out = tmp_path / "sim"
    subprocess.run([_smpc(), "simulate", "--controller=smooth", *args, f"--out={out}"], check=True, capture_output=True)
    with open(out / "trajectory.csv") as f:
        rows = list(csv.DictReader(f))
    return rows


def states(rows, names):
    return np.array([[float(r[n]) for n in names] for r in rows])


CART = ["p", "theta", "v", "omega"]


def test_cart_pole_state_topic_follows_simulate_and_takes_a_goal(tmp_path):
    goal = "2:p=0.5,theta=0"
    rc, log, rep, plant_log, out = loop(
        tmp_path,
        ["--model=cart_pole", "--task=upright", "--duration=6"],
        ["--model=cart_pole", "--task=upright", "--duration=6",
         "--goal-at=1:p=5,theta=0", "--goal-at=1.5:q=1", f"--goal-at={goal}", "--param-at=3:m_pole=0.2"],
    )
    assert rc == 0, log + plant_log
    sim = states(simulate(tmp_path, ["--model=cart_pole", "--task=upright", "--duration=6", f"--goal-at={goal}"]), CART)
    plant = np.array(rep["states"])
    assert plant.shape == sim.shape, (plant.shape, sim.shape)
    dev = np.max(np.abs(plant - sim))
    print(f"cart_pole upright over ROS 2: max state deviation from simulate {dev:.2e}; "
          f"round trip median {1e3 * rep['rtt_median_s']:.3f} ms p99 {1e3 * rep['rtt_p99_s']:.3f} ms")
    assert dev <= 0.02
    assert abs(plant[-1, 0] - 0.5) <= 0.05 and abs(plant[-1, 1]) <= 0.05
    summary = json.loads((out / "summary.json").read_text())
    assert summary["retargets"] == 1
    # The goal outside the track and the one over a state the model does not have were
    # refused, each with a diagnostic, and the old goal kept.
    refused = [d["message"] for d in rep["diagnostics"] if d["level"] == 1 and "goal refused" in d["message"]]
    assert len(refused) == 2 and "`q`" in refused[1], rep["diagnostics"]
    # Parameters: none of the built-in models declares an online one (a diagnostic).
    assert any(d["level"] == 1 and "parameters refused" in d["message"] and "m_pole" in d["message"]
               for d in rep["diagnostics"]), rep["diagnostics"]
    assert summary["realtime"]["state_losses"] == 0 and summary["realtime"]["link_safe_samples"] == 0


def test_paper_arm_joint_states_follows_simulate(tmp_path):
    rc, log, rep, plant_log, out = loop(
        tmp_path,
        ["--model=three_link_planar", "--task=reach", "--state-topic=joint_states", "--duration=3"],
        ["--model=three_link_planar", "--task=reach", "--duration=3", "--joints=theta1,theta2,theta3"],
    )
    assert rc == 0, log + plant_log
    names = ["px", "py", "theta1", "theta2", "theta3"]
    sim = states(simulate(tmp_path, ["--model=three_link_planar", "--task=reach", "--duration=3"]), names)
    plant = np.array(rep["states"])
    dev = np.max(np.abs(plant - sim))
    print(f"three_link_planar reach over ROS 2 (joint_states): max state deviation from simulate {dev:.2e}")
    assert dev <= 0.02
    # The tools' topics decode in Cyclone DDS (CDR is positional: a field out of order would
    # not): the endpoint along the plan (N + 1 stages), the predicted set as a sphere.
    tools = rep["tools"]
    assert tools["plans"] > 0 and tools["sets"] > 0, tools
    import smooth_mpc
    horizon = {m["name"]: m for m in smooth_mpc.models()}["three_link_planar"]["horizon"]
    assert len(tools["plan"]) == horizon + 1 and all(abs(p[2]) == 0.0 for p in tools["plan"]), tools["plan"]
    assert tools["set"]["type"] == 2 and tools["set"]["frame"] == "world" and tools["set"]["diameter"] > 0, tools["set"]


def test_a_target_published_mid_run_is_reached(tmp_path):
    rc, log, rep, plant_log, out = loop(
        tmp_path,
        ["--model=three_link_planar", "--task=reach", "--state-topic=joint_states", "--duration=6"],
        ["--model=three_link_planar", "--task=reach", "--duration=6", "--joints=theta1,theta2,theta3",
         "--target-at=1:1,5.5", "--target-at=2:9,9"],
    )
    assert rc == 0, log + plant_log
    summary = json.loads((out / "summary.json").read_text())
    end = rep["states"][-1]
    print(f"three_link_planar: target (1, 5.5) published at 1 s, endpoint at the end ({end[0]:.4f}, {end[1]:.4f})")
    assert summary["retargets"] == 1
    assert np.hypot(end[0] - 1.0, end[1] - 5.5) <= 0.05
    assert any(d["level"] == 1 and "target refused" in d["message"] for d in rep["diagnostics"]), rep["diagnostics"]


def test_a_silent_plant_gets_the_safe_input_within_the_timeout(tmp_path):
    rc, log, rep, plant_log, out = loop(
        tmp_path,
        ["--model=cart_pole", "--task=upright", "--duration=6", "--max-silence=4"],
        ["--model=cart_pole", "--task=upright", "--duration=6", "--silent-after=1", "--listen=1.5"],
    )
    # The node ends with the lost link (exit 2) after 4 timeouts, its files written.
    assert rc == 2 and "no valid state from the plant for 4 samples" in log, log
    first = rep["silence"][0]
    timeout = 3 * 0.05 / TIME_SCALE
    print(f"cart_pole: the safe input {first[0] * 1e3:.1f} ms after the plant went silent (timeout {timeout * 1e3:.0f} ms)")
    assert first[1] == [0.0]
    assert timeout <= first[0] + 0.01 <= timeout + 0.05
    assert any(d["level"] == 2 for d in rep["diagnostics"]), rep["diagnostics"]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "error" and summary["realtime"]["link_safe_samples"] >= 1


@pytest.mark.parametrize("kind,topic", [("short", "state"), ("nan", "state"), ("missing", "joint_states"), ("stale", "joint_states")])
def test_a_bad_state_message_gets_the_documented_reaction(tmp_path, kind, topic):
    node = ["--model=cart_pole", "--task=upright", "--duration=2", f"--state-topic={topic}"]
    plant = ["--model=cart_pole", "--task=upright", "--duration=2", "--inject=10:" + kind]
    if topic == "joint_states":
        plant += ["--joints=p,theta", "--velocities=v,omega"]
    rc, log, rep, plant_log, out = loop(tmp_path, node, plant)
    summary = json.loads((out / "summary.json").read_text())
    rt = summary["realtime"]
    # Sample 10's message is not a state: the safe input answers it.
    assert rep["inputs"][10] == [0.0], (kind, rep["inputs"][8:12])
    assert rt["link_safe_samples"] == 1, (kind, rt)
    if kind == "nan":
        assert rt["bad_states"] == 1 and rt["link"]["refused"] == 0, rt
    else:
        # Dropped by the node, counted, a diagnostic at WARN naming why.
        why = {"short": "3 values, model `cart_pole` has 4 states", "missing": "no joint `p`", "stale": "stale message"}[kind]
        assert rt["link"]["refused"] == 1 and rt["state_losses"] == 1, rt
        assert any(d["level"] == 1 and why in d["message"] for d in rep["diagnostics"]), rep["diagnostics"]
    assert rc == 0, log


def test_a_joint_missing_at_start_up_is_refused_by_name(tmp_path):
    rc, log, rep, plant_log, out = loop(
        tmp_path,
        ["--model=three_link_planar", "--task=reach", "--state-topic=joint_states", "--duration=1"],
        ["--model=three_link_planar", "--task=reach", "--duration=1", "--joints=theta1,theta3"],
    )
    assert rc == 2, log
    assert "no joint `theta2`" in log and "not starting" in log, log
