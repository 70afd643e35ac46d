"""Shared fixtures: the `smpc` binary the package must agree with."""

import os
import pathlib
import subprocess

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[2]


@pytest.fixture(scope="session")
def smpc_bin():
    """The release `smpc` that `cargo xtask test` builds (or $SMPC_BIN), absolute."""
    binary = pathlib.Path(os.environ.get("SMPC_BIN", ROOT / "target" / "release" / "smpc")).resolve()
    if not binary.exists():
        pytest.fail(f"no smpc binary at {binary}: run `cargo build --release` or set SMPC_BIN")
    return binary


@pytest.fixture(scope="session")
def smpc(smpc_bin):
    """Runs `smpc ARGS...` and returns the CompletedProcess."""
    binary = smpc_bin

    def run(*args, check=True):
        p = subprocess.run([str(binary), *map(str, args)], capture_output=True, text=True)
        if check and p.returncode != 0:
            raise AssertionError(f"smpc {' '.join(map(str, args))} failed:\n{p.stderr}")
        return p

    return run


def cli_error(p):
    """The message of `smpc`'s `error: ...` (the text after the prefix, to the end)."""
    assert p.returncode == 2, (p.returncode, p.stderr)
    at = p.stderr.index("error: ")
    return p.stderr[at + len("error: "):].rstrip()


def read_csv(path):
    """trajectory.csv / campaign.csv as (header, rows of cells)."""
    lines = pathlib.Path(path).read_text().splitlines()
    return lines[0].split(","), [line.split(",") for line in lines[1:]]


#: campaign.csv's wall-time columns (they differ between any two executions).
WALL = {"solve_median_s", "solve_p99_s", "solve_max_s"}


def assert_same_campaign(a, b):
    """campaign.json and envelope.csv byte for byte, campaign.csv but for its wall times."""
    for name in ("campaign.json", "envelope.csv"):
        assert (a / name).read_bytes() == (b / name).read_bytes(), name
    ha, ra = read_csv(a / "campaign.csv")
    hb, rb = read_csv(b / "campaign.csv")
    assert ha == hb and len(ra) == len(rb)
    keep = [i for i, h in enumerate(ha) if h not in WALL]
    assert [[r[i] for i in keep] for r in ra] == [[r[i] for i in keep] for r in rb]
