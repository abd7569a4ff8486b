"""The documentation site builds with warnings as errors (a broken reference, a malformed
docstring or a missing page fails), from the stored notebook outputs (nothing is executed), and
every public name is on its API pages."""
import inspect
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def site(tmp_path_factory):
    """The site, built once for this module's checks: (the Sphinx process, the html folder)."""
    out = tmp_path_factory.mktemp("site")
    proc = subprocess.run([sys.executable, "-m", "sphinx", "-E", "-W", "--keep-going", "-q", "-b", "html",
                           "-d", str(out / "doctrees"), str(ROOT / "docs"), str(out / "html")],
                          capture_output=True, text=True, timeout=600)
    return proc, out / "html"


@pytest.mark.slow
def test_docs_build_without_warnings(site):
    proc, html = site
    assert proc.returncode == 0, proc.stderr[-5000:]
    for page in ("index", "installation", "api/derive", "api/solvers", "notebooks/getting_started",
                 "notebooks/from_sympy_mechanics"):
        assert (html / f"{page}.html").exists(), page
    api = (html / "api" / "derive.html").read_text()
    assert "from_mechanics" in api and "euler_lagrange" in api


def _public_names():
    """(where, name, the anchors that document it) for every name of the public ``__all__`` lists:
    dmech.derive, dmech.solvers, dmech.solvers.ocp and what dmech re-exports. The site documents
    the layers as ``derive.X`` and ``solvers.X`` (how they are imported: ``from dmech import ...``);
    an object exported twice (``solvers.ocp.TrajectoryProblem`` is ``solvers.TrajectoryProblem``)
    is documented once."""
    import dmech
    from dmech import derive, solvers
    from dmech.solvers import ocp

    layers = [(derive, "derive"), (solvers, "solvers"), (ocp, "solvers.ocp")]

    def anchors(obj, name):
        out = set()
        if inspect.ismodule(obj):
            out.add("module-" + obj.__name__.removeprefix("dmech."))
        for mod, prefix in layers:
            if name in mod.__all__ and getattr(mod, name) is obj:
                out |= {f"{prefix}.{name}", f"module-{prefix}.{name}"}
        return out

    names = [(prefix, n, anchors(getattr(mod, n), n)) for mod, prefix in layers for n in mod.__all__]
    names += [("dmech", n, anchors(getattr(dmech, n), n)) for n in dmech.__all__ if n != "__version__"]
    return names


@pytest.mark.slow
def test_every_public_name_is_on_the_api_pages(site):
    """Each name in those ``__all__`` lists has an entry (an anchor of an object description or a
    module) on the built API pages: a name added to ``__all__`` without a directive fails here."""
    proc, html = site
    assert proc.returncode == 0, proc.stderr[-5000:]
    ids = set()
    for page in (html / "api").glob("*.html"):
        ids |= set(re.findall(r'\bid="([^"]+)"', page.read_text()))
    names = _public_names()
    assert len(names) >= 150, len(names)
    missing = [f"{where}.{n}" for where, n, anchors in names if not anchors & ids]
    assert not missing, f"not on docs/api/*.rst: {missing}"


def test_public_docstrings_use_numpydoc_sections_only():
    """numpydoc drops a section it does not know (``Parameters (all in SI units)``) from the page,
    with only a warning that -W does not catch: every public docstring parses without one."""
    import warnings

    from numpydoc.docscrape import NumpyDocString

    from dmech import derive, solvers
    from dmech.derive import models
    from dmech.solvers import native, ocp, rfde

    seen, problems = set(), []

    def check(obj, name):
        doc = inspect.getdoc(obj)
        if id(obj) in seen or not doc:
            return
        seen.add(id(obj))
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            NumpyDocString(doc)
        problems.extend(f"{name}: {w.message}" for w in caught)

    for mod in (derive, solvers, ocp, models, native, rfde):
        check(mod, mod.__name__)
        for n in mod.__all__:
            obj = getattr(mod, n)
            check(obj, f"{mod.__name__}.{n}")
            for attr, member in (vars(obj).items() if inspect.isclass(obj) else ()):
                member = getattr(member, "__func__", getattr(member, "fget", member))
                if not attr.startswith("_") and callable(member):
                    check(member, f"{mod.__name__}.{n}.{attr}")
    assert len(seen) >= 300, len(seen)
    assert not problems, problems


def test_user_facing_text_points_only_inside_the_repository():
    """README, guides and notebooks do not send readers to files outside the repository."""
    import json

    texts = {p.name: p.read_text() for p in [ROOT / "README.md", *(ROOT / "docs").glob("*.md")]}
    for p in (ROOT / "notebooks").glob("*.ipynb"):  # what the notebook says, not what it printed
        texts[p.name] = "\n".join("".join(c["source"]) for c in json.loads(p.read_text())["cells"])
    for name, text in texts.items():
        assert not re.search(r"\.\./shared|/work/|DESIGN\.md|DESIGN §", text), name
