"""`--mcap FILE` recordings (simulate, run, demo) read back with the Python `mcap` package:
one message per sample on each channel, and the values of trajectory.csv."""

import json
import math

import numpy as np
import pytest
from mcap.reader import make_reader

import smooth_mpc
from conftest import cli_error, read_csv


def messages(path):
    """{topic: [decoded JSON messages in order]}, with the schema names and log times."""
    out, schemas, times = {}, {}, {}
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        for ch in summary.channels.values():
            out.setdefault(ch.topic, [])
        for schema, channel, message in reader.iter_messages():
            m = json.loads(message.data)
            out[channel.topic].append(m)
            schemas[channel.topic] = (schema.encoding, json.loads(schema.data))
            times.setdefault(channel.topic, []).append(message.log_time)
    return out, schemas, times


def info(model):
    return next(m for m in smooth_mpc.models() if m["name"] == model)


def check_against_csv(path_mcap, path_csv, model, prefix="", predicts=False):
    msgs, schemas, times = messages(path_mcap)
    header, rows = read_csv(path_csv)
    col = {h: i for i, h in enumerate(header)}
    m = info(model)
    n = len(rows)
    counts = {t: len(msgs.get(f"{prefix}/{t}", [])) for t in ("state", "reference", "input", "solver", "plan", "predicted_set")}
    assert counts == {"state": n, "reference": n, "input": n - 1, "solver": n - 1, "plan": n - 1,
                      "predicted_set": n - 1 if predicts else 0}, counts
    worst = 0.0
    for k, (s, ref, row) in enumerate(zip(msgs[f"{prefix}/state"], msgs[f"{prefix}/reference"], rows)):
        assert s["k"] == k and ref["k"] == k
        for name in m["state_names"]:
            worst = max(worst, abs(s["x"][name] - float(row[col[name]])))
        for a in "xyz"[: m["npos"]]:
            worst = max(worst, abs(ref["endpoint"][a] - float(row[col[f"ref_{a}"]])))
        worst = max(worst, abs(s["pos_err"] - float(row[col["pos_err"]])), abs(s["t"] - float(row[col["t"]])))
        worst = max(worst, abs(s["stage_cost"] - float(row[col["stage_cost"]])))
    for k, (u, sv, row) in enumerate(zip(msgs[f"{prefix}/input"], msgs[f"{prefix}/solver"], rows)):
        for name in m["input_names"]:
            worst = max(worst, abs(u["u"][name] - float(row[col[name]])))
        cell = row[col["solve_time_s"]]
        assert (sv["solve_time_s"] is None) == (cell == "")
        if cell:
            worst = max(worst, abs(sv["solve_time_s"] - float(cell)))
        assert sv["fallback"] == (sv["failure"] is not None)
    # A model with named constraints or online parameters: one `constraints` message per
    # row, its g and parameter values those of trajectory.csv's g_ and p_ columns.
    named = [h for h in header if h.startswith(("g_", "p_"))]
    if named:
        assert len(msgs[f"{prefix}/constraints"]) == n
        for c, row in zip(msgs[f"{prefix}/constraints"], rows):
            for h in named:
                got = (c["g"] if h.startswith("g_") else c["parameters"])[h[2:]]
                worst = max(worst, abs(got - float(row[col[h]])))
    else:
        assert f"{prefix}/constraints" not in msgs
    assert worst <= 1e-12, worst
    # Timestamps are the samples' model time; every channel has a JSON Schema.
    assert times[f"{prefix}/state"] == [round(float(r[col["t"]]) * 1e9) for r in rows]
    for topic, (encoding, schema) in schemas.items():
        assert encoding == "jsonschema" and schema["type"] == "object", topic
    return msgs, worst


@pytest.mark.parametrize("model,controller,kw", [
    ("cart_pole", "smooth", ["--task", "upright", "--disturbance", "uniform", "--seed", "4"]),
    ("unicycle", "ideal", ["--task", "park"]),
    ("torque_arm", "rti", ["--task", "hold_tip", "--disturbance", "sinusoid"]),
])
def test_simulate_mcap_is_the_trajectory(smpc, tmp_path, model, controller, kw):
    smpc("simulate", "--model", model, "--controller", controller, *kw, "--duration", "2",
         "--out", tmp_path, "--mcap", tmp_path / "run.mcap")
    msgs, worst = check_against_csv(tmp_path / "run.mcap", tmp_path / "trajectory.csv", model,
                                    predicts=controller == "smooth")
    print(f"{model} {controller}: max |mcap - csv| = {worst:.1e}")
    states = msgs["/state"]
    names = info(model)["state_names"]
    summary = json.loads((tmp_path / "summary.json").read_text())
    for k, p in enumerate(msgs["/plan"]):
        assert p["start_k"] <= k and len(p["x"]) >= 2
        if controller != "smooth":
            # OCP 1's plan starts at the state measured at its sample.
            assert p["start_k"] == k
            assert max(abs(p["x"][0][n] - states[k]["x"][n]) for n in names) <= 1e-12
    if controller == "smooth":
        # The predicted sets, checked against the states that came: summary.json's containment.
        checked = {}
        for p in msgs["/predicted_set"]:
            x = states[p["for_k"]]["x"] if p["for_k"] < len(states) else None
            if x is not None:
                checked[p["for_k"]] = math.dist([x[n] for n in names], [p["x_hat"][n] for n in names]) <= p["radius"]
        assert checked and summary["containment"] == pytest.approx(sum(checked.values()) / len(checked))


def test_run_mcap_is_the_trajectory(smpc, tmp_path):
    for controller in ("smooth", "rti"):
        out = tmp_path / controller
        smpc("run", "--model", "cart_pole", "--task", "upright", "--controller", controller, "--time-scale", "10",
             "--duration", "1.5", "--out", out, "--mcap", out / "run.mcap")
        check_against_csv(out / "run.mcap", out / "trajectory.csv", "cart_pole", predicts=controller == "smooth")


def test_demo_mcap_holds_every_run(smpc, tmp_path):
    smpc("demo", "--out", tmp_path / "demo", "--mcap", tmp_path / "demo.mcap")
    for task in ("reach", "track"):
        for controller in ("ideal", "time-triggered", "smooth", "rti"):
            check_against_csv(tmp_path / "demo.mcap", tmp_path / "demo" / task / controller / "trajectory.csv",
                              "three_link_planar", prefix=f"/{task}/{controller}", predicts=controller == "smooth")


def test_an_unwritable_mcap_is_an_error_naming_it(smpc, tmp_path):
    bad = tmp_path / "no" / "such" / "dir" / "run.mcap"
    p = smpc("simulate", "--model", "cart_pole", "--task", "upright", "--controller", "smooth", "--duration", "0.5",
             "--out", tmp_path / "out", "--mcap", bad, check=False)
    assert cli_error(p).startswith(f"--mcap {bad}: ")
    assert not bad.parent.exists()


def test_python_simulate_records_the_same_mcap(tmp_path):
    r = smooth_mpc.simulate("cart_pole", "smooth", task="upright", duration=1.0, out=tmp_path, mcap=tmp_path / "py.mcap")
    msgs, _ = check_against_csv(tmp_path / "py.mcap", tmp_path / "trajectory.csv", "cart_pole", predicts=True)
    assert len(msgs["/state"]) == len(r.data)
