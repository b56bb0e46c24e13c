"""Shared fixtures: the repository, the CLI binary the Python calls are held to, scratch folders."""

import os
import subprocess
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]


def _binary() -> Path:
    given = os.environ.get("HEVSWEEP_BIN")
    if given:
        return Path(given)
    for profile in ("release", "debug"):
        b = REPO / "target" / profile / "hevsweep"
        if b.exists():
            return b
    raise RuntimeError(
        "no hevsweep binary: build it (cargo build --release) or set HEVSWEEP_BIN; scripts/test.sh does both"
    )


@pytest.fixture(scope="session")
def repo() -> Path:
    return REPO


@pytest.fixture(scope="session")
def cli():
    """Runs the CLI with arguments; returns the completed process (check=True)."""
    binary = _binary()

    def call(*args, cwd=REPO, check=True):
        p = subprocess.run(
            [str(binary), *map(str, args)],
            cwd=cwd,
            capture_output=True,
            text=True,
            env={**os.environ, "RUST_BACKTRACE": "0"},
        )
        if check and p.returncode != 0:
            raise AssertionError(f"hevsweep {' '.join(map(str, args))} failed:\n{p.stderr}")
        return p

    return call


@pytest.fixture()
def variants_design(tmp_path, repo) -> Path:
    """The base design with three listed variants, as a file the CLI runs."""
    p = tmp_path / "three.toml"
    p.write_text(
        f'base = "{repo / "designs" / "renegade_4xe.toml"}"\n'
        'name = "three"\n'
        '[[variants]]\nname = "small"\n"battery.n_series" = 96\n"battery.n_parallel" = 8\n'
        '[[variants]]\nname = "base"\n'
        '[[variants]]\nname = "large"\n"battery.n_series" = 128\n"battery.n_parallel" = 14\n'
        '"ecms.alpha_g_per_ah" = 100.0\n'
    )
    return p
