"""smooth-mpc from Python: robust tube-based smooth MPC for the built-in robot models.

The same code as the ``smpc`` command line, reached without a subprocess: every function
takes keyword arguments named after ``smpc``'s flags (``task``, ``goal``, ``target``,
``start``, ``reference``, ``disturbance``, ``eta``, ``seed``, ``m`` for
``--delay-steps``, ``horizon``, ``duration``, ``linearise`` and the fault flags), turns
them into those flags and hands them to ``smpc``'s own parser and checks, so that

* a bad argument raises :class:`ValueError` with the message ``smpc`` prints (without its
  ``error:`` prefix), and a failed run :class:`RuntimeError`;
* a :class:`Controller` stepped against a :class:`Plant` of the same arguments gives the
  trajectory of ``smpc simulate`` (bit for bit: the same solver, the same plant).

Solves release the GIL. Arrays are ``numpy.float64``; :meth:`SimulationResult.to_pandas`
needs pandas. ``python -m smooth_mpc.campaign`` runs a campaign's shards on Ray.

Example::

    import smooth_mpc
    ctrl = smooth_mpc.Controller("cart_pole", kind="smooth", task="upright")
    plant = smooth_mpc.Plant("cart_pole", task="upright", disturbance="uniform", seed=3)
    for k in range(50):
        u = ctrl.step(k, k * ctrl.sample_period, plant.state)
        plant.step(u)
        ctrl.prepare()
"""

from __future__ import annotations

import io
import json
import os
from dataclasses import dataclass
from typing import Any, Iterable, Mapping, Optional, Sequence, Union

import numpy as np

from . import _native

__all__ = [
    "Controller",
    "Plant",
    "SimulationResult",
    "CampaignResult",
    "models",
    "check",
    "simulate",
    "campaign",
    "merge",
]

__version__: str = _native.__version__

#: What ``reference=`` accepts: a CSV file's path, a 2-D array (see :func:`simulate`), or
#: a pandas DataFrame whose columns are the table's header.
Reference = Union[str, "os.PathLike[str]", np.ndarray, Any]

# Where a run's files would go when nobody writes them (smpc requires --out).
_NO_OUT = "-"


def _num(v: Any) -> str:
    """A number as smpc parses it back exactly (Python's shortest round-trip repr)."""
    if isinstance(v, (bool, np.bool_)):
        raise TypeError(f"expected a number, got {v!r}")
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    return repr(float(v))


def _named(v: Union[str, Mapping[str, float]]) -> str:
    """``NAME=VALUE,...`` from a mapping (or a string given as is)."""
    if isinstance(v, str):
        return v
    return ",".join(f"{k}={_num(x)}" for k, x in v.items())


def _models_by_name() -> dict:
    return {m["name"]: m for m in models()}


def _reference_text(model: str, reference: Any, columns: Optional[Sequence[str]]) -> Optional[str]:
    """The CSV text of an in-memory reference table, or None for a path (or none)."""
    if reference is None or isinstance(reference, (str, os.PathLike)):
        return None
    if hasattr(reference, "columns") and hasattr(reference, "to_numpy"):  # a DataFrame
        columns = [str(c) for c in reference.columns] if columns is None else list(columns)
        data = np.asarray(reference.to_numpy(), dtype=np.float64)
    else:
        data = np.asarray(reference, dtype=np.float64)
    if data.ndim != 2:
        raise ValueError(f"reference: expected a 2-D table (rows of t and values), got shape {data.shape}")
    if columns is None:
        info = _models_by_name().get(model)
        if info is None:
            raise ValueError(f"reference: unknown model `{model}`")
        width = data.shape[1]
        if width == 1 + info["npos"]:
            columns = ["t"] + [f"endpoint_{a}" for a in "xyz"[: info["npos"]]]
        elif width == 1 + info["nx"]:
            columns = ["t"] + list(info["state_names"])
        else:
            raise ValueError(
                f"reference: {width} columns; give reference_columns, or t and the "
                f"{info['npos']} endpoint coordinates, or t and the {info['nx']} states "
                f"({', '.join(info['state_names'])})"
            )
    if len(columns) != data.shape[1]:
        raise ValueError(f"reference: {len(columns)} column names for {data.shape[1]} columns")
    out = io.StringIO()
    out.write(",".join(columns) + "\n")
    for row in data:
        out.write(",".join(repr(float(v)) for v in row) + "\n")
    return out.getvalue()


def _run_argv(
    model: str,
    *,
    task: Optional[str] = None,
    goal: Union[None, str, Mapping[str, float]] = None,
    goal_at: Optional[Mapping[float, Union[str, Mapping[str, float]]]] = None,
    target: Optional[Iterable[float]] = None,
    start: Union[None, str, Mapping[str, float]] = None,
    reference: Any = None,
    parameters: Union[None, str, "os.PathLike[str]", Mapping[str, float]] = None,
    disturbance: Optional[str] = None,
    eta: Optional[float] = None,
    seed: Optional[int] = None,
    m: Optional[int] = None,
    horizon: Optional[int] = None,
    duration: Optional[float] = None,
    linearise: Optional[str] = None,
    measurement_noise: Optional[float] = None,
    nan_measurement_at: Optional[int] = None,
    fail_solve_at: Optional[int] = None,
    stuck_input_from: Optional[int] = None,
    allow_failures: bool = False,
    out: Union[None, str, "os.PathLike[str]"] = None,
) -> list:
    """smpc's flags for the arguments every run takes (``--flag=value``, so that negative
    numbers are values)."""
    if not isinstance(model, str):
        raise TypeError(f"model: expected a model name, got {model!r}")
    argv = [f"--model={model}"]

    def flag(name: str, value: Any, fmt=str) -> None:
        if value is not None:
            argv.append(f"--{name}={fmt(value)}")

    flag("task", task)
    flag("goal", goal, _named)
    if goal_at is not None:
        if not isinstance(goal_at, Mapping):
            raise TypeError(f"goal_at: expected a mapping of run times to goals, got {goal_at!r}")
        for t, g in goal_at.items():
            argv.append(f"--goal-at={_num(t)}:{_named(g)}")
    if target is not None:
        argv.append("--target=" + ",".join(_num(v) for v in np.atleast_1d(np.asarray(target, dtype=float))))
    flag("start", start, _named)
    if isinstance(reference, (str, os.PathLike)):
        argv.append(f"--reference={os.fspath(reference)}")
    if isinstance(parameters, (str, os.PathLike)):
        argv.append(f"--parameters={os.fspath(parameters)}")
    elif parameters is not None:
        if not isinstance(parameters, Mapping):
            raise TypeError(f"parameters: expected a mapping of online parameter names to values or a CSV path, got {parameters!r}")
        argv.append(f"--param={_named(parameters)}")
    flag("disturbance", disturbance)
    flag("eta", eta, _num)
    flag("seed", seed, _num)
    flag("delay-steps", m, _num)
    flag("horizon", horizon, _num)
    flag("duration", duration, _num)
    flag("linearise", linearise)
    flag("measurement-noise", measurement_noise, _num)
    flag("nan-measurement-at", nan_measurement_at, _num)
    flag("fail-solve-at", fail_solve_at, _num)
    flag("stuck-input-from", stuck_input_from, _num)
    if allow_failures:
        argv.append("--allow-failures")
    argv.append(f"--out={_NO_OUT if out is None else os.fspath(out)}")
    return argv


#: The keyword arguments of `_run_argv` (every run's flags).
_RUN_KEYS = (
    "task", "goal", "goal_at", "target", "start", "reference", "parameters", "disturbance", "eta", "seed", "m",
    "horizon", "duration", "linearise", "measurement_noise", "nan_measurement_at",
    "fail_solve_at", "stuck_input_from", "allow_failures", "out",
)


def _run_flags(kwargs: Mapping[str, Any]) -> dict:
    """The entries of a function's arguments that are every run's flags."""
    return {k: kwargs[k] for k in _RUN_KEYS if k in kwargs}


def models() -> list:
    """The built-in models: a list of dicts with ``name``, ``description``, ``nx``,
    ``nu``, ``npos``, ``horizon``, ``sample_period``, ``disturbance_bound``, the state and
    input names and bounds, the names of its ``tasks`` (``smpc models``), its
    ``parameters`` (name to value), ``safe_input`` (what a fail-safe applies) and
    ``initial_state``."""
    return json.loads(_native.models_json())


def check(model: str, *, m: int = 4) -> dict:
    """The constants the theory depends on (l1, l2, η_R, the tube, Theorem 1) for budget
    ``m``: the object ``smpc check --model MODEL --json`` prints."""
    return json.loads(_native.check_json(model, int(m)))


class Controller:
    """A controller of a built-in model.

    ``kind`` is ``"smooth"`` (Algorithm 2), ``"ideal"`` (OCP 1 to convergence every
    sample), ``"time-triggered"`` (OCP 1, its answer ``m`` samples late) or ``"rti"`` (one
    QP per sample). The task is the model's default, or ``task=`` (``"reach"``,
    ``"track"`` or a named task of the model), ``goal={"x": 2, ...}``, ``target=[x, y]``
    or ``reference=`` (a CSV path, a 2-D array of rows ``t, values...``, or a DataFrame);
    ``horizon``, ``m`` (the computation budget in samples), ``eta`` (the plant's
    disturbance bound, for the guarantee) and ``linearise`` as the ``smpc`` flags.

    :meth:`step` gives the input for a measured state; call :meth:`prepare` once the input
    is sent (the RTI controller's preparation phase; a step that was not given it runs it
    first). A measurement that is not finite or lies outside the state box by more than 5 %
    of a range's width is never given to the solver: the model's prediction from the last
    good one is (as ``smpc simulate`` and ``smpc run`` do), counted in
    ``stats["bad_measurements"]``.
    """

    def __init__(
        self,
        model: str,
        kind: str = "smooth",
        *,
        task: Optional[str] = None,
        goal: Union[None, str, Mapping[str, float]] = None,
        target: Optional[Iterable[float]] = None,
        start: Union[None, str, Mapping[str, float]] = None,
        reference: Reference = None,
        reference_columns: Optional[Sequence[str]] = None,
        parameters: Union[None, str, "os.PathLike[str]", Mapping[str, float]] = None,
        horizon: Optional[int] = None,
        m: Optional[int] = None,
        eta: Optional[float] = None,
        linearise: Optional[str] = None,
    ) -> None:
        argv = ["simulate", f"--controller={kind}"] + _run_argv(
            model,
            task=task,
            goal=goal,
            target=target,
            start=start,
            reference=reference,
            parameters=parameters,
            eta=eta,
            m=m,
            horizon=horizon,
            linearise=linearise,
        )
        self._c = _native.Controller(argv, _reference_text(model, reference, reference_columns))

    def step(self, k: int, t: float, x: Any) -> np.ndarray:
        """The input for sample ``k`` at time ``t`` [s] from the measured state ``x``
        (``nx`` numbers); the GIL is released during the solve."""
        return self._c.step(int(k), float(t), x)

    def prepare(self) -> None:
        """The preparation phase of the next sample (run it after the input is sent)."""
        self._c.prepare()

    def inject_solve_failure(self) -> None:
        """Fault injection: the next solve fails and the documented fallback runs."""
        self._c.inject_solve_failure()

    def set_goal(self, **states: float) -> None:
        """A new goal over named states (the others free), from the next solve on:
        ``ctrl.set_goal(p=1, theta=0)``. The equilibrium input, the terminal set and (smooth)
        the tube follow it. ``ValueError`` with ``smpc --goal``'s message when the model
        cannot take it (the controller then keeps its goal)."""
        self._c.set_goal([(str(k), float(v)) for k, v in states.items()])

    def set_target(self, xyz: Iterable[float]) -> None:
        """A new goal for the endpoint (as ``target=``), from the next solve on."""
        self._c.set_target([float(v) for v in xyz])

    def set_reference(self, t: Iterable[float], columns: Mapping[str, Iterable[float]]) -> None:
        """A new reference table, from the next solve on: times ``t`` [s] (run times; the
        last row is held after the end) and one sequence of values per named state or
        ``endpoint_x``/``endpoint_y``/``endpoint_z``."""
        t = [float(v) for v in t]
        names = list(columns)
        values = [[float(v) for v in columns[n]] for n in names]
        for n, v in zip(names, values):
            if len(v) != len(t):
                raise ValueError(f"reference: column `{n}` has {len(v)} values, `t` has {len(t)}")
        rows = ["t," + ",".join(names)]
        rows += [",".join(repr(c) for c in (t[i], *(v[i] for v in values))) for i in range(len(t))]
        self._c.set_reference("\n".join(rows) + "\n")

    def set_parameters(self, **values: float) -> None:
        """Values of the model's online parameters (``{value, online: [lo, hi]}`` in its
        model.yaml), held over the horizon from the next solve on; the others keep theirs.
        ``ValueError`` for a name that is not one, or a value outside its range."""
        self._c.set_parameters([(str(k), float(v)) for k, v in values.items()])

    @property
    def state_names(self) -> list:
        """The model's state names, in the order of ``x``."""
        return list(self._c.state_names)

    @property
    def input_names(self) -> list:
        """The model's input names, in the order of ``u``."""
        return list(self._c.input_names)

    @property
    def prediction(self) -> Optional[dict]:
        """The last predicted set (Lemma 3): ``{"k", "x_hat", "radius"}``, or None for
        controllers that do not predict."""
        p = self._c.prediction()
        if p is None:
            return None
        k, x_hat, radius = p
        return {"k": k, "x_hat": x_hat, "radius": radius}

    @property
    def stats(self) -> dict:
        """What the steps did: ``steps``, ``solves``, ``solve_times_s`` (wall time of each
        solve), ``step_times_s`` (wall time of each step inside Rust, without the call from
        Python), ``budget_s`` (the time a solve has: m·δ for the smooth and time-triggered
        controllers, δ for ideal and rti), ``misses`` (solves longer than the budget: on
        the real clock they miss their deadline), ``slack_uses``, ``fallbacks``,
        ``bad_measurements`` and ``failures`` (per kind: count and first sample)."""
        return json.loads(self._c.stats_json())

    @property
    def guarantee(self) -> Optional[dict]:
        """The robust guarantee (summary.json's ``guarantee``), or None."""
        g = self._c.guarantee_json()
        return None if g is None else json.loads(g)

    @property
    def kind(self) -> str:
        """``ideal``, ``rti``, ``time-triggered`` or ``smooth``."""
        return self._c.kind

    @property
    def model(self) -> str:
        """The model's name."""
        return self._c.model

    @property
    def sample_period(self) -> float:
        """The sample period δ [s]."""
        return self._c.sample_period


class Plant:
    """The simulated plant of a built-in model, as ``smpc simulate`` drives it: it starts
    at the task's initial state (``start=`` overrides it) and adds the ``disturbance``
    (``"none"``, ``"uniform"``, ``"worst-case"``, ``"sinusoid"``) of bound ``eta``
    (default: the model's declared one), seeded by ``seed``."""

    def __init__(
        self,
        model: str,
        *,
        task: Optional[str] = None,
        goal: Union[None, str, Mapping[str, float]] = None,
        target: Optional[Iterable[float]] = None,
        start: Union[None, str, Mapping[str, float]] = None,
        reference: Reference = None,
        reference_columns: Optional[Sequence[str]] = None,
        disturbance: Optional[str] = None,
        eta: Optional[float] = None,
        seed: Optional[int] = None,
    ) -> None:
        argv = ["simulate", "--controller=smooth"] + _run_argv(
            model,
            task=task,
            goal=goal,
            target=target,
            start=start,
            reference=reference,
            disturbance=disturbance,
            eta=eta,
            seed=seed,
        )
        self._p = _native.Plant(argv, _reference_text(model, reference, reference_columns))

    @property
    def state(self) -> np.ndarray:
        """The state now."""
        return self._p.state

    def step(self, u: Any) -> np.ndarray:
        """Applies ``u`` over one sample period; returns the new state. Raises
        RuntimeError when the state stops being finite."""
        return self._p.step(u)

    @property
    def sample_period(self) -> float:
        """The sample period δ [s]."""
        return self._p.sample_period


@dataclass
class SimulationResult:
    """One closed-loop run: ``summary`` (summary.json as a dict), ``columns`` (the header
    of trajectory.csv) and ``data`` (its rows; NaN where no solve ended)."""

    summary: dict
    columns: list
    data: np.ndarray

    def __getitem__(self, column: str) -> np.ndarray:
        """A column of the trajectory by its trajectory.csv name."""
        try:
            return self.data[:, self.columns.index(column)]
        except ValueError:
            raise KeyError(f"no column `{column}` (columns: {', '.join(self.columns)})") from None

    @property
    def t(self) -> np.ndarray:
        """Time of each sample [s]."""
        return self["t"]

    def _block(self, names: Sequence[str]) -> np.ndarray:
        return self.data[:, [self.columns.index(n) for n in names]]

    @property
    def x(self) -> np.ndarray:
        """The states, one row per sample."""
        info = _models_by_name()[self.summary["model"]]
        return self._block(info["state_names"])

    @property
    def u(self) -> np.ndarray:
        """The inputs applied from each sample (the last row, the final state, applies none:
        zeros, as in trajectory.csv)."""
        info = _models_by_name()[self.summary["model"]]
        return self._block(info["input_names"])

    def to_pandas(self):
        """The trajectory as a pandas DataFrame (needs pandas)."""
        try:
            import pandas as pd
        except ImportError as e:  # pragma: no cover - pandas is in the project's venv
            raise ImportError("SimulationResult.to_pandas needs pandas (pip install pandas)") from e
        return pd.DataFrame(self.data, columns=self.columns)


def _parse_trajectory(csv: str) -> tuple:
    lines = csv.splitlines()
    columns = lines[0].split(",")
    data = np.array(
        [[float(c) if c else np.nan for c in line.split(",")] for line in lines[1:]],
        dtype=np.float64,
    ).reshape(len(lines) - 1, len(columns))
    return columns, data


def simulate(
    model: str,
    controller: str = "smooth",
    *,
    task: Optional[str] = None,
    goal: Union[None, str, Mapping[str, float]] = None,
    goal_at: Optional[Mapping[float, Union[str, Mapping[str, float]]]] = None,
    target: Optional[Iterable[float]] = None,
    start: Union[None, str, Mapping[str, float]] = None,
    reference: Reference = None,
    reference_columns: Optional[Sequence[str]] = None,
    parameters: Union[None, str, "os.PathLike[str]", Mapping[str, float]] = None,
    disturbance: Optional[str] = None,
    eta: Optional[float] = None,
    seed: Optional[int] = None,
    m: Optional[int] = None,
    horizon: Optional[int] = None,
    duration: Optional[float] = None,
    linearise: Optional[str] = None,
    measurement_noise: Optional[float] = None,
    nan_measurement_at: Optional[int] = None,
    fail_solve_at: Optional[int] = None,
    stuck_input_from: Optional[int] = None,
    allow_failures: bool = False,
    out: Union[None, str, "os.PathLike[str]"] = None,
    mcap: Union[None, str, "os.PathLike[str]"] = None,
) -> SimulationResult:
    """One closed-loop run, ``smpc simulate``: the result holds summary.json and
    trajectory.csv in memory; with ``out=DIR`` the run files and plots are written there
    too; with ``mcap=FILE`` the run is recorded as MCAP (``smpc simulate --mcap``). A
    reference array has rows ``t, endpoint...`` or ``t, states...`` (or name its
    columns with ``reference_columns``). ``goal_at={1.0: {"p": 1, "theta": 0}}`` hands the
    controller a new goal from a run time on (``--goal-at``; ``summary["retargets"]``
    counts them). ``parameters={"cx": 1.0}`` holds online parameters over the run
    (``--param``), ``parameters="schedule.csv"`` schedules them (``--parameters``). More failed solves than 5 % raise RuntimeError unless
    ``allow_failures``."""
    argv = ["simulate", f"--controller={controller}"] + _run_argv(model, **_run_flags(locals()))
    if mcap is not None:
        argv.append(f"--mcap={os.fspath(mcap)}")
    summary, csv = _native.simulate(argv, _reference_text(model, reference, reference_columns), out is not None)
    columns, data = _parse_trajectory(csv)
    return SimulationResult(json.loads(summary), columns, data)


@dataclass
class CampaignResult:
    """A campaign (or one shard): ``summary`` (campaign.json as a dict), ``out`` (where
    its files are), ``ran`` (runs made by this call), ``wall_s`` and ``threads``."""

    summary: dict
    out: str
    ran: int
    wall_s: float
    threads: int


def campaign(
    model: str,
    *,
    runs: int,
    out: Union[str, "os.PathLike[str]"],
    controllers: Union[str, Sequence[str], None] = None,
    jobs: Optional[int] = None,
    shard: Union[None, str, Sequence[int]] = None,
    resume: bool = False,
    task: Optional[str] = None,
    goal: Union[None, str, Mapping[str, float]] = None,
    goal_at: Optional[Mapping[float, Union[str, Mapping[str, float]]]] = None,
    target: Optional[Iterable[float]] = None,
    start: Union[None, str, Mapping[str, float]] = None,
    reference: Union[None, str, "os.PathLike[str]"] = None,
    parameters: Union[None, str, "os.PathLike[str]", Mapping[str, float]] = None,
    disturbance: Optional[str] = None,
    eta: Optional[float] = None,
    seed: Optional[int] = None,
    m: Optional[int] = None,
    horizon: Optional[int] = None,
    duration: Optional[float] = None,
    linearise: Optional[str] = None,
    measurement_noise: Optional[float] = None,
    nan_measurement_at: Optional[int] = None,
    fail_solve_at: Optional[int] = None,
    stuck_input_from: Optional[int] = None,
    allow_failures: bool = False,
) -> CampaignResult:
    """``smpc campaign``: ``runs`` seeded runs per controller (seeds ``seed`` ..
    ``seed + runs``) on ``jobs`` threads, or only shard ``shard`` (``"i/n"`` or
    ``(i, n)``) of them; writes campaign.csv, campaign.json, envelope.csv and the plots
    under ``out``. ``reference`` is a CSV path here (the campaign records its hash)."""
    if reference is not None and not isinstance(reference, (str, os.PathLike)):
        raise TypeError("campaign: reference must be a CSV file's path (its hash is part of the campaign's spec)")
    argv = ["campaign"] + _run_argv(model, **_run_flags(locals()))
    argv.append(f"--runs={_num(runs)}")
    if controllers is not None:
        argv.append("--controllers=" + (controllers if isinstance(controllers, str) else ",".join(controllers)))
    if jobs is not None:
        argv.append(f"--jobs={_num(jobs)}")
    if shard is not None:
        argv.append("--shard=" + (shard if isinstance(shard, str) else "/".join(_num(v) for v in shard)))
    if resume:
        argv.append("--resume")
    return _campaign_argv(argv)


def _campaign_argv(argv: list) -> CampaignResult:
    """Runs ``smpc campaign ARGV``."""
    text, ran, wall, threads = _native.campaign(argv)
    out = next(a.split("=", 1)[1] for a in reversed(argv) if a.startswith("--out="))
    return CampaignResult(json.loads(text), out, ran, wall, threads)


def merge(shards: Sequence[Union[str, "os.PathLike[str]"]], out: Union[str, "os.PathLike[str]"]) -> dict:
    """``smpc campaign-merge``: merges shard directories into ``out`` (the unsharded
    campaign's files); returns campaign.json as a dict."""
    return json.loads(_native.merge([os.fspath(s) for s in shards], os.fspath(out)))
