"""The walkthrough notebook runs top to bottom (nbclient), fast, and leaves its outputs."""

from __future__ import annotations

import time
from pathlib import Path

import pytest

nbformat = pytest.importorskip("nbformat")
nbclient = pytest.importorskip("nbclient")
pytest.importorskip("ipykernel")
pytest.importorskip("matplotlib")

NOTEBOOK = Path(__file__).resolve().parents[1] / "notebooks" / "walkthrough.ipynb"


def _text(nb) -> str:
    out = []
    for cell in nb.cells:
        for o in cell.get("outputs", []):
            if o.get("output_type") == "stream":
                out.append(o.get("text", ""))
            elif "data" in o and "text/plain" in o["data"]:
                out.append(o["data"]["text/plain"])
    return "\n".join(out)


def test_walkthrough_runs_top_to_bottom(tmp_path, monkeypatch):
    out = tmp_path / "out"
    monkeypatch.setenv("FG_HANDEYE_NOTEBOOK_OUT", str(out))
    monkeypatch.delenv("MPLBACKEND", raising=False)  # the kernel's inline backend captures figures
    nb = nbformat.read(NOTEBOOK, as_version=4)
    assert all(not c.get("outputs") for c in nb.cells if c.cell_type == "code"), "commit the notebook without outputs"
    t0 = time.perf_counter()
    client = nbclient.NotebookClient(nb, timeout=60, kernel_name="python3",
                                     resources={"metadata": {"path": str(tmp_path)}})
    client.execute()
    elapsed = time.perf_counter() - t0
    assert elapsed < 60, f"the notebook took {elapsed:.1f} s"
    errors = [o for c in nb.cells for o in c.get("outputs", []) if o.get("output_type") == "error"]
    assert not errors, errors
    text = _text(nb)
    assert "fg-handeye calibration" in text and "hand-eye flange_T_camera (1 sigma)" in text
    assert "NEES" in text and "1 sigma [deg]" in text
    assert (out / "report" / "index.html").is_file()
    assert (out / "walkthrough.rrd").is_file() and (out / "walkthrough.rrd").stat().st_size > 10_000
    # the residual figure was drawn inline (by plt.show in the cell that plots them)
    plot_cell = next(c for c in nb.cells if c.cell_type == "code" and "plt.subplots" in c.source)
    assert any("image/png" in o.get("data", {}) for o in plot_cell.outputs)
