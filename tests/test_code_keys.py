"""Cache keys hash the code that computes each stage; `rtrf-pipeline gc` removes unreferenced entries."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

from pipeline import cache
from pipeline.cli import main
from pipeline.code_digest import REPO_ROOT, code_digests, stage_modules
from pipeline.dag import Engine, Stage

STAGES = ["ingest", "poses", "frame", "views", "train", "evaluate", "mesh", "video", "report"]


def _repo_copy(tmp_path: Path) -> Path:
    root = tmp_path / "repo"
    for pkg in ("rtrf", "pipeline"):
        shutil.copytree(REPO_ROOT / pkg, root / pkg, ignore=shutil.ignore_patterns("__pycache__"))
    return root


def test_editing_a_module_changes_the_code_digest_of_the_stages_that_import_it_only(tmp_path):
    """A comment added to rtrf/trainer.py (which only the train stage imports) changes the train
    stage's code digests and no other stage's; one added to rtrf/cameras.py changes every stage
    that imports it, directly or through other modules."""
    root = _repo_copy(tmp_path)
    before = {s: code_digests(f"pipeline.stages.{s}", root) for s in STAGES}
    assert before == {s: code_digests(f"pipeline.stages.{s}", REPO_ROOT) for s in STAGES}
    with open(root / "rtrf" / "trainer.py", "a") as f:
        f.write("# edited\n")
    after = {s: code_digests(f"pipeline.stages.{s}", root) for s in STAGES}
    assert {s for s in STAGES if after[s] != before[s]} == {"train"}
    assert [m for m in after["train"] if after["train"][m] != before["train"][m]] == ["rtrf.trainer"]
    with open(root / "rtrf" / "cameras.py", "a") as f:
        f.write("# edited\n")
    users = {s for s in STAGES if "rtrf.cameras" in stage_modules(f"pipeline.stages.{s}", root)}
    assert {"ingest", "frame", "train", "mesh"} <= users
    changed = {s for s in STAGES if code_digests(f"pipeline.stages.{s}", root) != after[s]}
    assert changed == users


def test_imports_inside_functions_and_relative_imports_are_followed():
    """pipeline.stages.train imports rtrf.trainer at the top and pipeline.stages.frame relatively;
    pipeline.stages.mesh reaches rtrf.mesh.trained through the package; engine modules are left out."""
    train = stage_modules("pipeline.stages.train")
    assert {"rtrf.trainer", "pipeline.stages.frame", "pipeline.handoffs", "rtrf"} <= set(train)
    assert "rtrf.mesh.trained" in stage_modules("pipeline.stages.mesh")
    assert not {"pipeline.dag", "pipeline.cache", "pipeline.config", "pipeline.stages.spec"} & set(train)


def _toy(root: Path) -> list[Stage]:
    """Three stages computed by modules of a repository copy at `root`: a (rtrf/toy_a.py), b
    after a (rtrf/toy_b.py), c apart (rtrf/toy_c.py)."""

    def run(name):
        def go(ctx):
            (ctx.out / "out.txt").write_text(name + "".join((p / "out.txt").read_text() for p in ctx.inputs.values()))
            return {}

        return go

    return [
        Stage(n, 1, deps, lambda p: {}, run(n), code=code_digests(f"rtrf.toy_{n}", root))
        for n, deps in (("a", []), ("b", ["a"]), ("c", []))
    ]


def _toy_run(tmp_path: Path) -> tuple[Path, Path]:
    """(the toy repository, the output folder) after a first run of the three toy stages."""
    root = tmp_path / "repo"
    (root / "rtrf").mkdir(parents=True)
    (root / "rtrf" / "__init__.py").write_text("")
    for n in "abc":
        (root / "rtrf" / f"toy_{n}.py").write_text(f"X = '{n}'\n")
    out = tmp_path / "out"
    Engine(_toy(root), out, {}, None).run(["b", "c"])
    return root, out


def test_a_code_change_reruns_its_stage_and_the_dependents_only(tmp_path, capsys):
    """Editing the module of stage a re-runs a and b (whose key chains a's entry), not c; the
    reason names the changed module."""
    root, out = _toy_run(tmp_path)
    (root / "rtrf" / "toy_a.py").write_text("X = 'a, edited'\n")
    capsys.readouterr()
    results = Engine(_toy(root), out, {}, None).run(["b", "c"])
    assert {r.name: r.action for r in results} == {"a": "ran", "b": "ran", "c": "reused"}
    assert "code.rtrf.toy_a" in capsys.readouterr().out


def test_gc_removes_only_entries_nothing_points_to(tmp_path, capsys):
    """After a run with another code version of stage a, the old a and b entries are garbage: gc
    --dry-run lists them and removes nothing; gc removes them and a leftover tmp folder, keeps the
    linked entries and the work folders; the next run reuses everything."""
    root, out = _toy_run(tmp_path)
    old = {n: (out / n).resolve() for n in "ab"}
    (root / "rtrf" / "toy_a.py").write_text("X = 'a2'\n")
    Engine(_toy(root), out, {}, None).run(["b", "c"])
    (out / "cache" / ".tmp" / "b-deadbeef").mkdir(parents=True)
    (out / "cache" / ".work" / "b-0123").mkdir(parents=True)
    linked = {p.resolve() for p in out.iterdir() if p.is_symlink()}
    capsys.readouterr()
    assert main(["gc", str(out), "--dry-run"]) == 0
    listed = capsys.readouterr().out
    assert all(f"would remove {old[n].relative_to(out)}" in listed for n in "ab") and old["a"].exists()
    assert main(["gc", str(out)]) == 0
    assert not old["a"].exists() and not old["b"].exists() and not (out / "cache" / ".tmp").exists()
    assert (out / "cache" / ".work" / "b-0123").exists()
    remaining = {m.parent.resolve() for m in (out / "cache").glob("*/*/manifest.json")}
    assert remaining == linked and all(cache.verify(e)[0] for e in remaining)
    state = json.loads((out / "state.json").read_text())
    assert {(out / r["entry"]).resolve() for r in state.values()} == linked
    results = Engine(_toy(root), out, {}, None).run(["b", "c"])
    assert {r.action for r in results} == {"reused"}


def test_gc_refuses_a_folder_this_tool_did_not_make(tmp_path, capsys):
    (tmp_path / "mine.txt").write_text("x")
    assert main(["gc", str(tmp_path)]) == 2
    assert "not an output folder" in capsys.readouterr().err and (tmp_path / "mine.txt").exists()
