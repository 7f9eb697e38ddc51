"""The cached DAG engine, with tiny fake stages (pure python run functions writing small files).

Graph used throughout:   a -> b -> c,   a -> d   (d does not depend on b).
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest

from pipeline import cache
from pipeline.dag import Engine, OutputLock, Stage
from pipeline.errors import PipelineError


class Fake:
    """Fake stages whose parameters come from a dict `plan`; records which stages ran."""

    def __init__(self):
        self.calls: list[str] = []
        self.fail: dict[str, BaseException] = {}
        self.hook = {}

    def _run(self, name):
        def run(ctx):
            self.calls.append(name)
            if name in self.hook:
                self.hook[name](ctx)
            inputs = "|".join(f"{d}:{(p / 'out.txt').read_text()}" for d, p in sorted(ctx.inputs.items()))
            (ctx.out / "out.txt").write_text(f"{name}({ctx.params['x']})<{inputs}>")
            (ctx.out / "sub").mkdir()
            (ctx.out / "sub" / "extra.json").write_text(json.dumps({"stage": name, "x": ctx.params["x"]}))
            if name in self.fail:
                raise self.fail[name]
            return {"x": ctx.params["x"]}

        return run

    def stages(self):
        def params(name):
            return lambda plan: {"x": plan[name]}

        return [
            Stage("a", 1, [], params("a"), self._run("a")),
            Stage("b", 1, ["a"], params("b"), self._run("b")),
            Stage("c", 1, ["b"], params("c"), self._run("c")),
            Stage("d", 1, ["a"], params("d"), self._run("d")),
        ]


@pytest.fixture
def fake():
    return Fake()


def make_engine(fake, out, plan, lines=None, source=None):
    lines = [] if lines is None else lines
    return Engine(fake.stages(), out, plan, source, lines.append), lines


def plan0():
    return {"a": 1, "b": 1, "c": 1, "d": 1}


def tmp_contents(out: Path) -> list[Path]:
    tmp = out / "cache" / ".tmp"
    return sorted(tmp.iterdir()) if tmp.exists() else []


def actions(results):
    return {r.name: r.action for r in results}


def run(fake, out, plan, targets=("c", "d"), force=frozenset()):
    lines: list[str] = []
    fake.calls.clear()
    engine, _ = make_engine(fake, out, plan, lines)
    results = engine.run(list(targets), set(force))
    return results, lines


def entry_of(out: Path, name: str) -> Path:
    state = json.loads((out / "state.json").read_text())
    return out / state[name]["entry"]


def test_first_run_runs_all_in_dependency_order(fake, tmp_path):
    """A first run on an empty folder runs every needed stage once, dependencies first, each with
    reason "no cache entry", and commits a verified entry per stage linked from OUT/<stage>."""
    results, lines = run(fake, tmp_path, plan0())
    assert [r.name for r in results] == ["a", "b", "c", "d"]
    assert fake.calls == ["a", "b", "c", "d"]
    assert all(r.action == "ran" and r.reason == "no cache entry" for r in results)
    for name in "abcd":
        assert f"[{name}] running: no cache entry" in lines
        manifest, problem = cache.verify(entry_of(tmp_path, name))
        assert manifest is not None, problem
        assert (tmp_path / name).is_symlink() and (tmp_path / name).resolve() == entry_of(tmp_path, name).resolve()
    assert (tmp_path / "c" / "out.txt").read_text() == "c(1)<b:b(1)<a:a(1)<>>>"
    assert tmp_contents(tmp_path) == []


def test_targets_select_only_what_they_need(fake, tmp_path):
    """Target `b` runs a and b only; c and d are neither run nor given entries."""
    results, _ = run(fake, tmp_path, plan0(), targets=["b"])
    assert [r.name for r in results] == ["a", "b"]
    assert not (tmp_path / "cache" / "c").exists() and not (tmp_path / "cache" / "d").exists()


def test_second_run_reuses_all(fake, tmp_path):
    """An identical second run runs nothing and prints `reused` for every stage, with the same keys."""
    first, _ = run(fake, tmp_path, plan0())
    second, lines = run(fake, tmp_path, plan0())
    assert fake.calls == []
    assert actions(second) == dict.fromkeys("abcd", "reused")
    assert [r.key for r in second] == [r.key for r in first]
    for name in "abcd":
        assert any(line.startswith(f"[{name}] reused") for line in lines)


def test_param_change_reruns_only_the_stage_and_its_dependents(fake, tmp_path):
    """Changing b's parameter re-runs b and c (which depends on b) and reuses a and d; b's printed
    reason names the changed parameter with its old and new value, c's names its changed input."""
    run(fake, tmp_path, plan0())
    results, lines = run(fake, tmp_path, dict(plan0(), b=2))
    assert actions(results) == {"a": "reused", "b": "ran", "c": "ran", "d": "reused"}
    assert fake.calls == ["b", "c"]
    reason = {r.name: r.reason for r in results}
    assert "params.x: 1 -> 2" in reason["b"]
    assert "[b] running: changed params.x: 1 -> 2" in lines
    assert "inputs.b" in reason["c"]
    assert (tmp_path / "c" / "out.txt").read_text() == "c(1)<b:b(2)<a:a(1)<>>>"


def test_changing_back_reuses_the_earlier_entry(fake, tmp_path):
    """Entries are keyed by content: going back to the first parameters reuses the first entries."""
    run(fake, tmp_path, plan0())
    run(fake, tmp_path, dict(plan0(), b=2))
    results, _ = run(fake, tmp_path, plan0())
    assert fake.calls == []
    assert actions(results) == dict.fromkeys("abcd", "reused")
    assert (tmp_path / "c" / "out.txt").read_text() == "c(1)<b:b(1)<a:a(1)<>>>"


def test_upstream_change_reruns_every_dependent(fake, tmp_path):
    """Changing a's parameter re-runs all four stages (all depend on a)."""
    run(fake, tmp_path, plan0())
    results, _ = run(fake, tmp_path, dict(plan0(), a=5))
    assert actions(results) == dict.fromkeys("abcd", "ran")
    assert "params.x: 1 -> 5" in results[0].reason


@pytest.mark.parametrize("rel", ["out.txt", "sub/extra.json"])
def test_deleted_file_in_entry_reruns_exactly_that_stage(fake, tmp_path, rel):
    """Deleting one file inside b's cache entry re-runs b alone, with reason "cache entry invalid:
    file ... missing"; the rebuilt output is identical, so c (downstream) is reused, as are a and d."""
    run(fake, tmp_path, plan0())
    (entry_of(tmp_path, "b") / rel).unlink()
    results, lines = run(fake, tmp_path, plan0())
    assert actions(results) == {"a": "reused", "b": "ran", "c": "reused", "d": "reused"}
    assert fake.calls == ["b"]
    assert f"[b] running: cache entry invalid: file {rel} missing" in lines
    assert cache.verify(entry_of(tmp_path, "b"))[0] is not None


def test_edited_file_in_entry_reruns_exactly_that_stage(fake, tmp_path):
    """Editing a file inside a's entry (same size, other bytes) is detected as "changed": a re-runs,
    and since its rebuilt output is identical, b, c and d are reused."""
    run(fake, tmp_path, plan0())
    f = entry_of(tmp_path, "a") / "out.txt"
    text = f.read_text()
    f.write_text(text.replace("a", "z"))
    assert len(f.read_text()) == len(text)
    results, lines = run(fake, tmp_path, plan0())
    assert actions(results) == {"a": "ran", "b": "reused", "c": "reused", "d": "reused"}
    assert "[a] running: cache entry invalid: file out.txt changed" in lines
    assert f.read_text() == text


def test_extra_file_in_entry_is_detected(fake, tmp_path):
    """A file added to an entry by hand makes the entry invalid ("unexpected file") and it is rebuilt
    without the stray file."""
    run(fake, tmp_path, plan0())
    (entry_of(tmp_path, "d") / "stray.txt").write_text("hello")
    results, lines = run(fake, tmp_path, plan0())
    assert actions(results)["d"] == "ran" and fake.calls == ["d"]
    assert "[d] running: cache entry invalid: unexpected file stray.txt" in lines
    assert not (entry_of(tmp_path, "d") / "stray.txt").exists()


def test_missing_manifest_is_a_partial_entry(fake, tmp_path):
    """An entry folder without its manifest (as a crash before commit could leave) is never used."""
    run(fake, tmp_path, plan0())
    (entry_of(tmp_path, "c") / "manifest.json").unlink()
    results, lines = run(fake, tmp_path, plan0())
    assert fake.calls == ["c"]
    assert "[c] running: cache entry invalid: entry has no manifest (partial)" in lines


def test_changed_rebuilt_output_reruns_dependents(fake, tmp_path):
    """When an invalid entry is rebuilt with different bytes (the stage is not deterministic),
    its dependents re-run too."""
    run(fake, tmp_path, plan0())
    (entry_of(tmp_path, "b") / "out.txt").unlink()
    fake.hook["b"] = lambda ctx: (ctx.out / "noise.txt").write_text("different")
    results, _ = run(fake, tmp_path, plan0())
    assert actions(results) == {"a": "reused", "b": "ran", "c": "ran", "d": "reused"}


@pytest.mark.parametrize("exc", [RuntimeError("boom"), KeyboardInterrupt()])
def test_failing_stage_leaves_no_entry_and_keeps_the_previous_one(fake, tmp_path, exc):
    """A stage whose run raises (an error or Ctrl-C) after writing files leaves no new entry and no
    tmp folder; the previous good entry of that stage is intact, still linked from OUT/b, and
    reused when the earlier parameters come back; the lock is released."""
    run(fake, tmp_path, plan0())
    good = entry_of(tmp_path, "b")
    good_manifest = (good / "manifest.json").read_text()
    fake.fail["b"] = exc
    with pytest.raises(type(exc)):
        run(fake, tmp_path, dict(plan0(), b=2))
    assert fake.calls == ["b"]
    assert [p.parent for p in (tmp_path / "cache" / "b").glob("*/manifest.json")] == [good]
    assert [p for p in (tmp_path / "cache" / "b").iterdir()] == [good]
    assert tmp_contents(tmp_path) == []
    assert cache.verify(good)[0] is not None and (good / "manifest.json").read_text() == good_manifest
    assert (tmp_path / "b").resolve() == good.resolve()
    assert entry_of(tmp_path, "b") == good  # state.json still names the good entry
    del fake.fail["b"]
    results, _ = run(fake, tmp_path, plan0())  # the lock was released
    assert actions(results) == dict.fromkeys("abcd", "reused")


def test_failing_stage_then_fixed_run_resumes_after_finished_stages(fake, tmp_path):
    """After a failure in c on the first run, the finished stages a and b are cached: the next run
    runs only c and d."""
    fake.fail["c"] = RuntimeError("boom")
    with pytest.raises(RuntimeError):
        run(fake, tmp_path, plan0())
    assert committed_names(tmp_path) == {"a", "b"}
    del fake.fail["c"]
    results, _ = run(fake, tmp_path, plan0())
    assert actions(results) == {"a": "reused", "b": "reused", "c": "ran", "d": "ran"}


def committed_names(out):
    return {p.parent.parent.name for p in (out / "cache").glob("*/*/manifest.json")}


def test_work_folder_survives_failure_and_is_removed_after_success(fake, tmp_path):
    """The per-key work folder (checkpoints) is kept when a stage fails, so a retry can resume from
    it, and removed once the stage has committed."""
    seen = []

    def hook(ctx):
        seen.append((ctx.work / "ckpt").exists())
        (ctx.work / "ckpt").write_text("state")

    fake.hook["a"] = hook
    fake.fail["a"] = RuntimeError("boom")
    with pytest.raises(RuntimeError):
        run(fake, tmp_path, plan0(), targets=["a"])
    works = list((tmp_path / "cache" / ".work").iterdir())
    assert len(works) == 1 and (works[0] / "ckpt").read_text() == "state"
    del fake.fail["a"]
    run(fake, tmp_path, plan0(), targets=["a"])
    assert seen == [False, True]
    assert not works[0].exists()


def test_second_engine_while_locked_says_another_run(fake, tmp_path):
    """While one run holds OUT/.lock, a second Engine on the same folder stops at once with a
    PipelineError saying another run uses the folder (naming the holder's pid) and writes nothing."""
    errors = []

    def hook(ctx):
        other, _ = make_engine(Fake(), tmp_path, plan0())
        try:
            other.run(["a"])
        except PipelineError as e:
            errors.append(e)

    fake.hook["b"] = hook
    results, _ = run(fake, tmp_path, plan0())
    assert len(errors) == 1
    assert "another run" in errors[0].message
    assert f"pid {os.getpid()}" in errors[0].message
    assert actions(results) == dict.fromkeys("abcd", "ran")  # the first run was not disturbed


def test_lock_held_by_an_outside_holder(fake, tmp_path):
    """With OUT/.lock held (as by another process), Engine.run raises PipelineError "another run"
    and runs no stage; once released, a run proceeds."""
    (tmp_path / "cache").mkdir()
    with OutputLock(tmp_path):
        engine, _ = make_engine(fake, tmp_path, plan0())
        with pytest.raises(PipelineError, match="another run"):
            engine.run(["c"])
    assert fake.calls == []
    results, _ = run(fake, tmp_path, plan0())
    assert actions(results) == dict.fromkeys("abcd", "ran")


def test_force_reruns_only_the_forced_stage(fake, tmp_path):
    """`--force b` re-runs b with reason "forced"; its rebuilt output is identical, so a, c and d
    are reused."""
    run(fake, tmp_path, plan0())
    results, lines = run(fake, tmp_path, plan0(), force={"b"})
    assert fake.calls == ["b"]
    assert actions(results) == {"a": "reused", "b": "ran", "c": "reused", "d": "reused"}
    assert "[b] running: forced" in lines
    assert len(list((tmp_path / "cache" / "b").iterdir())) == 1  # the old entry was replaced, not duplicated


def test_source_change_reruns_a_stage_that_hashes_its_source(tmp_path):
    """A stage with hashes_source re-runs when a file of the input folder changes (reason names the
    source), and not when only a hidden file is added."""
    src = tmp_path / "src"
    src.mkdir()
    (src / "photo.jpg").write_bytes(b"one")
    calls = []

    def run_fn(ctx):
        calls.append(1)
        (ctx.out / "n.txt").write_text(str(len(list(ctx.source.iterdir()))))
        return {}

    stages = [Stage("ingest", 1, [], lambda p: {}, run_fn, hashes_source=True)]
    out = tmp_path / "out"
    lines: list[str] = []
    Engine(stages, out, None, src, lines.append).run(["ingest"])
    (src / ".DS_Store").write_bytes(b"hidden")
    r = Engine(stages, out, None, src, lines.append).run(["ingest"])
    assert r[0].action == "reused"
    (src / "photo.jpg").write_bytes(b"two")
    r = Engine(stages, out, None, src, lines.append).run(["ingest"])
    assert r[0].action == "ran" and "source" in r[0].reason
    assert len(calls) == 2


def test_stage_version_bump_reruns(tmp_path):
    """Bumping a stage's version invalidates its cache (reason names the version)."""

    def make(version):
        return [Stage("a", version, [], lambda p: {}, lambda ctx: (ctx.out / "f").write_text("x") and {})]

    Engine(make(1), tmp_path, None, None, lambda s: None).run(["a"])
    r = Engine(make(2), tmp_path, None, None, lambda s: None).run(["a"])
    assert r[0].action == "ran" and "version: 1 -> 2" in r[0].reason


def test_leftover_tmp_and_trash_are_cleaned(fake, tmp_path):
    """Temporary folders and trash left by an interrupted process are removed by the next run."""
    run(fake, tmp_path, plan0())
    (tmp_path / "cache" / ".tmp" / "b-deadbeef").mkdir()
    (tmp_path / "cache" / ".tmp" / "b-deadbeef" / "half.txt").write_text("half")
    trash = tmp_path / "cache" / "b" / ".trash-xyz"
    trash.mkdir()
    results, _ = run(fake, tmp_path, plan0())
    assert actions(results) == dict.fromkeys("abcd", "reused")
    assert tmp_contents(tmp_path) == []
    assert not trash.exists()


def test_timings_file_is_checksummed_but_not_content(tmp_path):
    """Two entries that differ only in timings.json have the same content digest (a rebuilt
    deterministic stage does not re-run its dependents), yet an edited timings.json is still
    detected as a changed entry; any other file changes the digest."""
    entries = []
    for k, (seconds, body) in enumerate([(1.0, "a"), (2.0, "a"), (1.0, "b")]):
        e = tmp_path / f"e{k}"
        e.mkdir()
        (e / "out.txt").write_text(body)
        (e / cache.TIMINGS).write_text(f'{{"seconds": {seconds}}}')
        entries.append(cache.write_manifest(e, {"key": "k"})["digest"])
    assert entries[0] == entries[1] != entries[2]
    (tmp_path / "e0" / cache.TIMINGS).write_text('{"seconds": 9.0}')
    manifest, problem = cache.verify(tmp_path / "e0")
    assert manifest is None and "timings.json changed" in problem
