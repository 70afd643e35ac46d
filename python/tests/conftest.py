"""Shared fixtures: the `smpc` binary the package must agree with."""

import os
import pathlib
import subprocess

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[2]


@pytest.fixture(scope="session")
def smpc():
    """Runs `smpc ARGS...` (the release binary `cargo xtask test` builds, or $SMPC_BIN)
    and returns the CompletedProcess."""
    binary = pathlib.Path(os.environ.get("SMPC_BIN", ROOT / "target" / "release" / "smpc"))
    if not binary.exists():
        pytest.fail(f"no smpc binary at {binary}: run `cargo build --release` or set SMPC_BIN")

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
