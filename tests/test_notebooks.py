"""Every notebook in notebooks/ executes headless without errors, and every matplotlib figure it
makes keeps its plotted data inside the axes (a plot shows what its caption says: a clipped
curve is not 'bounded' because its axis ends early)."""
import inspect
import json
from pathlib import Path

import nbformat
import numpy as np
import pytest
from nbclient import NotebookClient

NOTEBOOKS = sorted((Path(__file__).resolve().parents[1] / "notebooks").glob("*.ipynb"))
REPORT = "__DMECH_AXES_REPORT__"


def data_outside_axes(fig, rtol=1e-9):
    """What of a figure's plotted data lies outside its axes' limits, as readable strings.

    Checked: every Line2D (``plot``, ``semilogy``, ``axhline``/``axvline`` in the coordinate they
    carry in data units), the offsets of scatter collections, and 3-D lines against x, y and z
    limits. NaN and inf are gaps (not drawn) and skipped; a non-positive value on a log axis is not
    drawn either, and counts as outside (the plot would hide it).
    """
    import numpy as np  # (also runs inside the notebook kernel, from its source)
    from matplotlib.collections import PathCollection

    def outside(values, lim, scale):
        v = np.asarray(values, dtype=float).ravel()
        v = v[~np.isnan(v) & ~np.isinf(v)]
        lo, hi = sorted(lim)
        if scale == "log":
            if (v <= 0).any():
                return f"{int((v <= 0).sum())} non-positive value(s) on a log axis"
            v, lo, hi = np.log10(v), np.log10(lo), np.log10(hi)
        tol = rtol * max(hi - lo, abs(hi), abs(lo), 1e-300)
        bad = (v < lo - tol) | (v > hi + tol)
        if bad.any():
            return f"{int(bad.sum())} of {v.size} points outside [{sorted(lim)[0]:.3g}, {sorted(lim)[1]:.3g}] " \
                   f"(data in [{np.min(values):.3g}, {np.max(values):.3g}])"
        return None

    problems = []
    for i, ax in enumerate(fig.axes):
        name = f"axes {i} ({ax.get_title() or ax.get_ylabel() or 'untitled'!r})"
        three_d = hasattr(ax, "get_zlim")
        checks = []
        for line in ax.get_lines():
            tr = line.get_transform()
            if three_d and hasattr(line, "get_data_3d"):
                x, y, z = line.get_data_3d()
                checks += [("x", x), ("y", y), ("z", z)]
            elif tr is ax.transData:
                checks += [("x", line.get_xdata()), ("y", line.get_ydata())]
            elif tr is ax.get_yaxis_transform():          # axhline: x in axes units, y data
                checks += [("y", line.get_ydata())]
            elif tr is ax.get_xaxis_transform():          # axvline
                checks += [("x", line.get_xdata())]
        if not three_d:
            for coll in ax.collections:
                if isinstance(coll, PathCollection) and coll.get_offset_transform() is ax.transData:
                    xy = np.asarray(coll.get_offsets(), dtype=float).reshape(-1, 2)
                    checks += [("x", xy[:, 0]), ("y", xy[:, 1])]
        for axis, values in checks:
            if len(values) == 0:
                continue
            lim = getattr(ax, f"get_{axis}lim")()
            scale = getattr(ax, f"get_{axis}scale")()
            msg = outside(values, lim, scale)
            if msg:
                problems.append(f"{name}, {axis}: {msg}")
    return problems


# Run in the kernel before the notebook's first cell: after every cell (before the inline backend
# shows and closes its figures), each open pyplot figure is checked and the result kept.
SETUP = inspect.getsource(data_outside_axes) + f"""
def _dmech_check_figures():
    import sys
    _dmech_axes["cell"] += 1   # the set-up cell is 0, the notebook's code cells 1, 2, ...
    if "matplotlib.pyplot" not in sys.modules:
        return
    from matplotlib._pylab_helpers import Gcf
    try:
        for manager in Gcf.get_all_fig_managers():
            fig = manager.canvas.figure
            _dmech_axes["figures"] += 1
            for p in data_outside_axes(fig):       # a figure left open is checked again: report it once
                if (manager.num, p) not in _dmech_axes["seen"]:
                    _dmech_axes["seen"].add((manager.num, p))
                    _dmech_axes["problems"].append(f"code cell {{_dmech_axes['cell']}}, figure {{manager.num}}: {{p}}")
    except Exception as exc:   # a broken check must fail the test, not pass it
        _dmech_axes["problems"].append(f"the check itself failed: {{exc!r}}")

_dmech_axes = {{"figures": 0, "problems": [], "cell": -1, "seen": set()}}
get_ipython().events.callbacks["post_execute"].insert(0, _dmech_check_figures)
"""
FINISH = f"import json; _dmech_axes.pop('seen'); print({REPORT!r} + json.dumps(_dmech_axes))"


def _execute(path):
    nb = nbformat.read(path, as_version=4)
    nb.cells.insert(0, nbformat.v4.new_code_cell(SETUP))
    nb.cells.append(nbformat.v4.new_code_cell(FINISH))
    NotebookClient(nb, timeout=600, kernel_name="python3", resources={"metadata": {"path": str(path.parent)}}).execute()
    return nb


@pytest.mark.slow
@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.stem for p in NOTEBOOKS])
def test_notebook_runs_with_its_data_inside_the_axes(path):
    nb = _execute(path)
    errors = [o for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", []) if o.output_type == "error"]
    assert not errors, errors
    text = "".join(o.get("text", "") for o in nb.cells[-1].outputs if o.output_type == "stream")
    assert REPORT in text, nb.cells[-1].outputs
    report = json.loads(text.split(REPORT, 1)[1])
    n_code = sum(1 for c in nb.cells[1:-1] if c.cell_type == "code" and c.source.strip())
    assert report["cell"] == n_code, (report["cell"], n_code)   # the check ran after every cell
    assert not report["problems"], "\n".join(report["problems"])
    n_plots = sum(1 for c in json.loads(path.read_text())["cells"] if c["cell_type"] == "code"
                  for o in c.get("outputs", []) if "image/png" in o.get("data", {}))
    assert report["figures"] >= n_plots, (report["figures"], n_plots)   # every stored plot was checked


def test_the_axes_check_sees_clipped_data():
    """The check fails on what it is for: the getting-started notebook's old right panel (its
    axis ended at 0.3 |min| while the largest error was ~10 |min|), a log axis hiding zeros."""
    import matplotlib.pyplot as plt

    t = np.linspace(0, 10, 200)
    lo, hi = -1e-3 + 0 * t, 1.1e-2 + 0 * t
    fig, ax = plt.subplots(1, 3)
    try:
        ax[0].plot(t, hi)
        ax[0].plot(t, lo)
        ax[0].axhline(0)
        assert data_outside_axes(fig) == []
        ax[0].set_ylim(1.3 * lo.min(), -0.3 * lo.min())
        (clipped,) = data_outside_axes(fig)
        assert "axes 0" in clipped and ", y:" in clipped and "200 of 200" in clipped
        ax[0].set_ylim(-2e-3, 2e-2)
        ax[0].axhline(0.5)                                      # a reference line off the axes
        assert len(data_outside_axes(fig)) == 1
        ax[1].semilogy(t, np.abs(np.sin(t)) + 1e-18)
        ax[1].semilogy(t, np.full_like(t, np.nan))              # a gap is not data
        assert len(data_outside_axes(fig)) == 1
        ax[1].semilogy(t, np.abs(np.sin(t)))                    # sin(0) = 0: not drawn on a log axis
        assert any("non-positive" in p for p in data_outside_axes(fig))
        ax[2].scatter([0, 1], [0, 1])
        ax[2].set_xlim(0.5, 2)
        assert any(p.startswith("axes 2") and ", x:" in p for p in data_outside_axes(fig))
    finally:
        plt.close(fig)
