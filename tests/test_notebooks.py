"""The example notebooks run from top to bottom (tiny configuration: APSOJAX_NB_FAST=1, 3 frames).

The notebooks execute one after the other, each in its own kernel: their time is almost all XLA compilation
(the inverse kinematics and radius calibration of frame 0, one frame program per method), and the second
kernel reads the first one's calibration and inverse kinematics programs from the session's persistent
compilation cache (tests/conftest.py) instead of compiling them beside it. (Run side by side they compiled
each twice; under pytest-xdist the other worker has the second core anyway.)
"""

from __future__ import annotations

import asyncio
from pathlib import Path

import pytest

nbformat = pytest.importorskip("nbformat")
nbclient = pytest.importorskip("nbclient")

NOTEBOOKS = Path(__file__).resolve().parents[1] / "notebooks"
NAMES = ("00_quickstart", "01_hpso_vs_apso")


@pytest.fixture(scope="module")
def executed(tmp_path_factory):
    """name -> (executed notebook, exception or None, working folder)."""
    folders = {n: tmp_path_factory.mktemp(n) for n in NAMES}

    async def run(name):
        nb = nbformat.read(NOTEBOOKS / f"{name}.ipynb", as_version=4)
        unexecuted = all(
            not c.get("outputs") and c.get("execution_count") is None for c in nb.cells if c.cell_type == "code"
        )
        client = nbclient.NotebookClient(
            nb, timeout=600, kernel_name="python3", resources={"metadata": {"path": str(folders[name])}}
        )
        try:
            await client.async_execute()
        except Exception as e:  # noqa: BLE001 - reported by the test of this notebook
            return nb, e, folders[name], unexecuted
        return nb, None, folders[name], unexecuted

    async def run_all():
        return [await run(n) for n in NAMES]  # in turn: the second reuses the first's compiled programs

    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("APSOJAX_NB_FAST", "1")
        mp.setenv("APSOJAX_NB_FRAMES", "3")
        # one trial: 01's APSO program is then 00's (same configuration and batch), read from the cache
        mp.setenv("APSOJAX_NB_TRIALS", "1")
        results = asyncio.run(run_all())
    return dict(zip(NAMES, results))


@pytest.mark.parametrize("name", NAMES)
def test_notebook_runs(name, executed):
    nb, error, folder, unexecuted = executed[name]
    assert unexecuted, f"notebooks/{name}.ipynb: commit it without outputs"
    if error is not None:
        pytest.fail(f"notebooks/{name}.ipynb failed:\n{error}")
    assert list(folder.rglob("*.png")), f"{name} wrote no figures"
    images = [o for c in nb.cells if c.cell_type == "code" for o in c.outputs if "image/png" in o.get("data", {})]
    assert images, f"{name} displayed no images"
