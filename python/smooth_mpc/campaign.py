"""A campaign's shards on Ray: ``python -m smooth_mpc.campaign [--address ADDR]
[--shards N] [--num-cpus N] SMPC-CAMPAIGN-FLAGS...``.

The seeds are split into ``N`` disjoint shards (``smpc campaign --shard i/N``), each run
as one Ray task of one CPU (on a local Ray instance by default, on the cluster at
``--address`` otherwise), its progress printed as shards finish, and the shards merged by
``smpc campaign-merge``'s code. The result is the unsharded local campaign's:
``campaign.json`` and ``envelope.csv`` byte for byte, ``campaign.csv`` but for its three
wall-time columns (solve times differ between any two executions).

A task sends its shard's three files back to the driver (no shared file system is
needed); the workers import ``smooth_mpc``, so on a cluster every node needs the package
(the same wheel: ``cargo xtask venv`` builds it under ``target/wheels``). The flags after
this module's own are ``smpc campaign``'s (``--model``, ``--runs``, ``--out``, …);
``--shard``, ``--jobs`` and ``--resume`` are the module's to set and are refused.

``smpc campaign --backend ray [--address ADDR] …`` runs this module with
``$SMPC_PYTHON`` (default ``python3``).
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
import time
from typing import Optional, Sequence

from . import CampaignResult, _campaign_argv, merge

#: The files of a shard that the merge reads.
SHARD_FILES = ("campaign.csv", "campaign.json", "envelope.csv")


def _shard_task(argv: Sequence[str], index: int, count: int):
    """Runs shard ``index/count`` of ``smpc campaign ARGV`` in a scratch directory and
    returns its files' bytes, the runs it made and its wall time."""
    import tempfile

    with tempfile.TemporaryDirectory(prefix="smpc-shard-") as d:
        out = os.path.join(d, "shard")
        r = _campaign_argv(["campaign", *argv, f"--shard={index}/{count}", "--jobs=1", f"--out={out}"])
        files = {}
        for name in SHARD_FILES:
            with open(os.path.join(out, name), "rb") as f:
                files[name] = f.read()
    return index, files, r.ran, r.wall_s


def _value(argv: Sequence[str], flag: str) -> Optional[str]:
    """The value of ``--flag V`` or ``--flag=V`` in ``argv`` (the last one), or None."""
    found = None
    for i, a in enumerate(argv):
        if a == flag and i + 1 < len(argv):
            found = argv[i + 1]
        elif a.startswith(flag + "="):
            found = a.split("=", 1)[1]
    return found


def _without(argv: Sequence[str], flag: str) -> list:
    out, skip = [], False
    for a in argv:
        if skip:
            skip = False
        elif a == flag:
            skip = True
        elif not a.startswith(flag + "="):
            out.append(a)
    return out


def run_on_ray(
    argv: Sequence[str],
    *,
    address: Optional[str] = None,
    shards: Optional[int] = None,
    num_cpus: Optional[int] = None,
    progress=sys.stderr,
) -> CampaignResult:
    """Runs ``smpc campaign ARGV`` (its flags, without ``--shard``/``--jobs``/``--resume``)
    as Ray tasks and merges them into its ``--out``. ``shards`` defaults to four per CPU of
    the cluster (at most one per run); ``num_cpus`` sizes a local instance (default: all
    cores). Returns the merged campaign; ``ran`` counts every shard's runs, ``wall_s`` is
    the driver's wall time from the first task to the merged files, ``threads`` the
    cluster's CPUs."""
    argv = list(argv)
    for refused in ("--shard", "--jobs", "--resume"):
        if any(a == refused or a.startswith(refused + "=") for a in argv):
            raise ValueError(f"{refused}: set by the Ray backend (one shard per task, one thread each)")
    out = _value(argv, "--out")
    runs = _value(argv, "--runs")
    if out is None:
        raise ValueError("the following required arguments were not provided:\n  --out <OUT>")
    if runs is None or not runs.isdigit() or int(runs) == 0:
        raise ValueError(f"--runs {runs}: expected a positive number of runs per controller")
    if shards is not None and shards < 1:
        raise ValueError(f"shards {shards}: expected at least 1")
    base = _without(argv, "--out")

    import ray

    started_here = not ray.is_initialized()
    if started_here:
        if address:
            ray.init(address=address, log_to_driver=False)
        else:
            ray.init(num_cpus=num_cpus, include_dashboard=False, log_to_driver=False)
    try:
        cpus = int(ray.cluster_resources().get("CPU", 1))
        n = min(int(runs), shards or 4 * max(cpus, 1))
        task = ray.remote(num_cpus=1)(_shard_task)
        t0 = time.perf_counter()
        pending = [task.remote(base, i, n) for i in range(1, n + 1)]
        done = {}
        ran = 0
        while pending:
            ready, pending = ray.wait(pending, num_returns=1)
            try:
                index, files, shard_ran, shard_wall = ray.get(ready[0])
            except ray.exceptions.RayTaskError as e:
                # The shard's own ValueError / RuntimeError, with smpc's message.
                cause = getattr(e, "cause", None)
                if isinstance(cause, Exception):
                    raise cause from None
                raise
            done[index] = files
            ran += shard_ran
            if progress is not None:
                print(
                    f"shard {index}/{n}: {shard_ran} runs in {shard_wall:.1f} s "
                    f"({len(done)}/{n} shards, {time.perf_counter() - t0:.1f} s)",
                    file=progress,
                    flush=True,
                )
    finally:
        if started_here:
            ray.shutdown()
    parts = os.path.abspath(out) + ".ray-shards"
    shutil.rmtree(parts, ignore_errors=True)
    dirs = []
    for index in sorted(done):
        d = os.path.join(parts, str(index))
        os.makedirs(d)
        for name, data in done[index].items():
            with open(os.path.join(d, name), "wb") as f:
                f.write(data)
        dirs.append(d)
    summary = merge(dirs, out)
    shutil.rmtree(parts, ignore_errors=True)
    return CampaignResult(summary, out, ran, time.perf_counter() - t0, cpus)


def main(args: Optional[Sequence[str]] = None) -> int:
    """``python -m smooth_mpc.campaign``."""
    parser = argparse.ArgumentParser(
        prog="python -m smooth_mpc.campaign",
        description="Run `smpc campaign` as shards on Ray and merge them (the flags not listed here are smpc campaign's).",
    )
    parser.add_argument("--address", help="the Ray cluster's address [default: a local instance]")
    parser.add_argument("--shards", type=int, help="number of shards [default: 4 per CPU, at most one per run]")
    parser.add_argument("--num-cpus", type=int, help="CPUs of the local instance [default: all cores]")
    ours, rest = parser.parse_known_args(args)
    try:
        r = run_on_ray(rest, address=ours.address, shards=ours.shards, num_cpus=ours.num_cpus)
    except (ValueError, RuntimeError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(
        f"{r.ran} runs in {r.wall_s:.1f} s on Ray ({r.threads} CPUs, {r.ran / r.wall_s:.1f} runs/s); "
        f"wrote {r.out}/campaign.csv, campaign.json, envelope.csv and the plots"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
