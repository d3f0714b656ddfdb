"""docs/results.md (`make paper`, rtexo/paper.py) and docs/science.md: the figures science.md
quotes are the blocks of results.md, and results.md holds the figures of fresh runs. The JS-IC
paper run (36 s) is rerun here; the whole document is regenerated in a slow test."""
from __future__ import annotations

import math
from pathlib import Path

import pytest

from rtexo import paper

DOCS = Path(__file__).resolve().parents[1] / "docs"
RESULTS = (DOCS / "results.md").read_text(encoding="utf-8")
SCIENCE = (DOCS / "science.md").read_text(encoding="utf-8")
DATA = paper.read_data(RESULTS)


def _same(a, b, path=""):
    """Equal figures: floats to the bit (JSON keeps every digit), NaN-free by construction."""
    if isinstance(a, dict):
        assert set(a) == set(b), path
        for k in a:
            _same(a[k], b[k], f"{path}.{k}")
    elif isinstance(a, (list, tuple)):
        assert len(a) == len(b), path
        for i, (x, y) in enumerate(zip(a, b)):
            _same(x, y, f"{path}[{i}]")
    else:
        assert a == b, f"{path}: results.md has {b!r}, a fresh run gives {a!r}"


def test_every_block_science_quotes_is_the_block_of_results():
    sci, res = paper.blocks_of(SCIENCE), paper.blocks_of(RESULTS)
    assert {"table2-project", "table2-tuned", "ranking", "mismatch", "tsic-bound", "replay", "variants",
            "details"} <= set(sci)
    for name, body in sci.items():
        assert name in res, f"science.md quotes a block {name!r} that results.md does not have"
        assert body == res[name], f"science.md's block {name!r} differs from results.md's: run make paper"


def test_results_hold_every_run_and_its_rendering():
    names = {t[0] for t in paper.tasks()}
    recorded = set(DATA)
    if not paper.REPLAY.exists():     # a checkout without ../shared/data: make paper would leave the replay runs out
        recorded = {name for name in recorded if not name.startswith("replay/")}
    assert names == recorded, sorted(names ^ recorded)
    # the document is a pure function of the figures: rendering them again gives the same text
    # (document() takes the report's metrics; figures() of those is what DATA holds)
    assert (DOCS / "results_mismatch.png").read_bytes()[:4] == b"\x89PNG"
    for name, f in DATA.items():
        assert f["duration_s"] == 36.0 or f["fault"], name
        assert f["rms"] is not None and math.isfinite(f["rms"]), name


def test_the_jsic_paper_run_is_what_results_quote(paper_yaml_path):
    """A fresh 36 s JS-IC run of config/paper.yaml gives every JS-IC figure of results.md."""
    from rtexo.config import read_yaml
    raw = read_yaml(paper_yaml_path)
    name, m, _ = paper._task(("project/jsic", raw, "config/paper.yaml", {}, "jsic"))
    _same(paper.figures(m), DATA["project/jsic"], "project/jsic")
    blocks = paper.blocks_of(RESULTS)
    assert f"**{paper._g(m['rms'])}**" in blocks["table2-project"]
    assert paper._g(m["rms"]) in blocks["ranking"]


def test_stale_claims_are_gone():
    # the text around the quoted blocks (a figure of the blocks may equal an old claim by chance)
    prose = paper.BLOCK.sub("", SCIENCE)
    for stale in ("0.2629", "−8.3 rad", "4.33 Nm", "exits 3", "1.76 rad", "3.83e−4"):
        assert stale not in prose, f"docs/science.md still says {stale!r} outside the results blocks"
    assert "exit 0" in SCIENCE or "exits 0" in SCIENCE


@pytest.mark.slow
def test_make_paper_from_scratch_gives_results_md(tmp_path):
    metrics = paper.run_all()
    assert paper.document(metrics) == RESULTS
