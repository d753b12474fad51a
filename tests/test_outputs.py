"""No input is ever destroyed or silently overwritten: the shared writer (morphnet.util.files) and every
command that writes — an output that is an input is refused before anything is written, an existing output
needs overwrite=true, two writers of one output never mix (the second is refused with one line), run
directories are unique per run, and the misuse cases of merge and train end in one line naming the problem.
"""

from __future__ import annotations

import csv
import json
import multiprocessing
import os
import re
import subprocess
import sys
import threading
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hydra import compose, initialize_config_dir

from morphnet.datagen import DatasetExistsError, MergeError, generate, merge, shard_path
from morphnet.util.files import (
    OutputBusyError,
    OutputExistsError,
    SameFileError,
    check_output,
    locked,
    locked_dir,
    publish,
    write_json,
    write_text,
)
from morphnet.util.hydra import conf_dir
from tests.conftest import run_python
from tests.test_datagen import make_cfg, quiet
from tests.test_surrogate_helpers import QUIET, keep_threads, train_config


def script(app: str, args: list[str], cwd: Path) -> subprocess.Popen[str]:
    """A console script as a user starts it (one torch thread, no full tracebacks)."""
    env = {k: v for k, v in os.environ.items() if k != "HYDRA_FULL_ERROR"}
    env["OMP_NUM_THREADS"] = "1"
    cmd = [sys.executable, "-m", f"morphnet.cli.{app}", *args]
    return subprocess.Popen(cmd, cwd=cwd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def finish(proc: subprocess.Popen[str]) -> tuple[int, str, str]:
    out, err = proc.communicate(timeout=300)
    return proc.returncode, out, err


def one_line_error(app: str, err: str) -> str:
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"morphnet-{app}: error: "), err[-3000:]
    assert "Traceback" not in err
    return lines[0]


def strict_json(path: Path) -> Any:
    def refuse(token: str) -> None:
        raise ValueError(f"{path}: not JSON ({token})")

    return json.loads(path.read_text(), parse_constant=refuse)


def leftovers(directory: Path) -> list[str]:
    """Temporary and lock files left in a directory."""
    return sorted(p.name for p in directory.iterdir() if ".tmp" in p.name or p.name.endswith(".lock"))


# ------------------------------------------------------------------------------------------ the writer
def test_writer_refuses_inputs_existing_files_and_directories(tmp_path: Path) -> None:
    src = tmp_path / "in.csv"
    src.write_text("a\n1\n")
    link = tmp_path / "link.csv"
    link.symlink_to(src)
    for name in (src, link, tmp_path / "." / "in.csv"):
        with pytest.raises(SameFileError, match="is also an input"):
            check_output(name, inputs=[None, src], overwrite=True)
    with pytest.raises(OutputExistsError, match="pass overwrite=true"):
        write_text(src, "b\n")
    with pytest.raises(OutputExistsError, match="is a directory"):
        check_output(tmp_path, overwrite=True)
    assert src.read_text() == "a\n1\n"
    write_text(src, "b\n", overwrite=True)
    assert src.read_text() == "b\n"
    assert leftovers(tmp_path) == []


def test_writer_is_atomic_and_writes_strict_json(tmp_path: Path) -> None:
    out = tmp_path / "o.txt"
    out.write_text("old")
    with pytest.raises(RuntimeError, match="boom"), publish(out, overwrite=True) as tmp:
        tmp.write_text("half of the new")
        raise RuntimeError("boom")
    assert out.read_text() == "old" and leftovers(tmp_path) == []
    with publish(tmp_path / "a.npy") as tmp:  # the temporary file keeps the suffix: np.save adds none
        assert tmp.suffix == ".npy" and tmp.parent == tmp_path
        np.save(tmp, np.arange(3))
    assert np.load(tmp_path / "a.npy").tolist() == [0, 1, 2]
    write_json(tmp_path / "s.json", {"a": float("nan"), "b": [1.0, float("inf")], "c": np.float64(2.5)})
    assert strict_json(tmp_path / "s.json") == {"a": None, "b": [1.0, None], "c": 2.5}


def test_second_writer_thread_is_refused(tmp_path: Path) -> None:
    out = tmp_path / "o.txt"
    inside, release = threading.Event(), threading.Event()
    errors: list[BaseException] = []

    def first() -> None:
        with publish(out) as tmp:
            tmp.write_text("first\n")
            inside.set()
            release.wait(30)

    t = threading.Thread(target=first)
    t.start()
    assert inside.wait(30)
    try:
        with pytest.raises(OutputBusyError, match="being written by another process"):
            write_text(out, "second\n", overwrite=True)
    except BaseException as exc:  # pragma: no cover - keep the thread from hanging
        errors.append(exc)
    release.set()
    t.join(30)
    assert not errors and out.read_text() == "first\n"
    assert leftovers(tmp_path) == []


def _write_many(path: str, tag: str, start: Any, results: Any) -> None:
    start.wait(30)
    try:
        write_text(path, "".join(f"{tag},{i}\n" for i in range(200_000)), overwrite=True)
        results.put(("ok", tag))
    except OutputBusyError as exc:
        results.put(("busy", str(exc)))


def test_two_writer_processes_never_mix(tmp_path: Path) -> None:
    ctx = multiprocessing.get_context("fork")
    out = tmp_path / "o.csv"
    for _ in range(3):
        start, results = ctx.Event(), ctx.Queue()
        procs = [ctx.Process(target=_write_many, args=(str(out), t, start, results)) for t in "AB"]
        for p in procs:
            p.start()
        start.set()
        for p in procs:
            p.join(60)
        outcomes = [results.get(timeout=10) for _ in procs]
        assert any(kind == "ok" for kind, _ in outcomes), outcomes
        lines = out.read_text().splitlines()
        assert len(lines) == 200_000 and len({line.split(",")[0] for line in lines}) == 1  # one writer's
    assert leftovers(tmp_path) == []


# ------------------------------------------------------------------------------------------ merge
@pytest.fixture(scope="module")
def shards(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    """Three shards of one small job (seed 7) and shard 1 of the same job with seed 8."""
    base = tmp_path_factory.mktemp("merge")
    out = base / "m.h5"
    for i in range(3):
        generate(make_cfg(out, n_samples=192, shard=i, num_shards=3), echo=quiet)
    other = base / "other" / "m.h5"
    generate(make_cfg(other, n_samples=192, shard=1, num_shards=3, seed=8), echo=quiet)
    return {
        "out": out,
        "paths": [shard_path(out, i, 3) for i in range(3)],
        "other": shard_path(other, 1, 3),
    }


def test_merge_into_one_of_its_shards_is_refused_before_writing(
    shards: dict[str, Any], tmp_path: Path
) -> None:
    paths = shards["paths"]
    before = [p.read_bytes() for p in paths]
    for target in (paths[0], paths[0].parent / "." / paths[0].name):
        with pytest.raises(MergeError, match=r"is shard 0 .*would destroy its samples"):
            merge(target, shards=paths, overwrite=True, echo=quiet)
    assert [p.read_bytes() for p in paths] == before
    assert leftovers(paths[0].parent) == []
    # the console script: one line, exit 1, the shard intact
    proc = script(
        "merge", [f"out={paths[1]}", f"shards=[{','.join(map(str, paths))}]", "overwrite=true"], tmp_path
    )
    rc, _, err = finish(proc)
    assert rc == 1 and "is shard 1" in one_line_error("merge", err)
    assert [p.read_bytes() for p in paths] == before


def test_merge_misuse_is_one_clear_line(shards: dict[str, Any], tmp_path: Path) -> None:
    paths = shards["paths"]
    with pytest.raises(MergeError, match=r"out: the directory .*nowhere does not exist"):
        merge(tmp_path / "nowhere" / "m.h5", shards=paths, echo=quiet)
    assert not (tmp_path / "nowhere").exists()
    with pytest.raises(MergeError, match=r"different config than .* \(seed: 7 → 8\)"):
        merge(tmp_path / "m.h5", shards=[paths[0], shards["other"], paths[2]], echo=quiet)
    with pytest.raises(
        MergeError, match=r"3 shards but 2 were given: missing shard 2 \(m-shard-00002-of-00003"
    ):
        merge(tmp_path / "m.h5", shards=paths[:2], echo=quiet)
    with pytest.raises(MergeError, match=r"missing shards 0, 2 \(m-shard-00000-of-00003\.h5, m-shard-00002"):
        merge(tmp_path / "m.h5", shards=[paths[1]], echo=quiet)
    assert leftovers(tmp_path) == []


def test_merge_second_writer_is_refused(shards: dict[str, Any], tmp_path: Path) -> None:
    out = tmp_path / "m.h5"
    with locked(out, what="out"), pytest.raises(OutputBusyError, match="being written by another process"):
        merge(out, shards=shards["paths"], echo=quiet)
    assert not out.exists()
    results: list[Any] = []

    def one() -> None:
        try:
            results.append(merge(out, shards=shards["paths"], echo=quiet)["n_samples"])
        except OutputBusyError as exc:
            results.append(exc)

    threads = [threading.Thread(target=one) for _ in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(60)
    assert 192 in results and all(r == 192 or isinstance(r, OutputBusyError) for r in results), results
    from morphnet.data import read_attrs

    assert read_attrs(out)["n_samples"] == 192 and leftovers(tmp_path) == []


# ------------------------------------------------------------------------------------------ generate
def test_generate_two_writers_of_one_output(tmp_path: Path) -> None:
    """Two jobs of different configs for one out: one publishes, the other is refused (busy, or the file
    it finds has another config) — never a silent replacement."""
    out = tmp_path / "g.h5"
    results: list[Any] = []

    def one(n: int) -> None:
        try:
            results.append(generate(make_cfg(out, n_samples=n), echo=quiet)["path"])
        except DatasetExistsError as exc:
            results.append(exc)

    threads = [threading.Thread(target=one, args=(n,)) for n in (64, 128)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(120)
    ok = [r for r in results if not isinstance(r, BaseException)]
    refused = [r for r in results if isinstance(r, DatasetExistsError)]
    assert len(ok) == 1 and len(refused) == 1, results
    assert re.search(r"another morphnet-generate process|different config", str(refused[0]))
    from morphnet.data import read_attrs

    assert read_attrs(out)["n_samples"] in (64, 128)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["g.h5"]  # no work directory or temp file left


# ------------------------------------------------------------------------------------------ predict
@pytest.fixture(scope="module")
def predict_files(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    from tests.test_surrogate import _surrogate

    base = tmp_path_factory.mktemp("predict")
    ckpt = _surrogate().save(base / "surrogate.pt")
    u = np.random.default_rng(0).uniform(-0.05, 0.05, size=(3000, 2))
    x = base / "x.csv"
    with x.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["note", "B_x", "B_z"])
        w.writerows([["n", repr(float(a)), repr(float(b))] for a, b in u])
    return {"ckpt": ckpt, "csv": x}


def predict_cfg(overrides: list[str]) -> Any:
    with initialize_config_dir(config_dir=str(conf_dir()), version_base="1.3"):
        return compose("predict", overrides=overrides)


def test_predict_output_that_is_its_input_or_exists_is_refused(
    predict_files: dict[str, Path], tmp_path
) -> None:
    from morphnet.cli.predict import run

    ckpt, x = predict_files["ckpt"], predict_files["csv"]
    before = x.read_bytes()
    with pytest.raises(SameFileError, match="is also an input"):
        run(
            predict_cfg([f"ckpt={ckpt}", f"input={x}", f"output={x.parent / '.' / x.name}", "overwrite=true"])
        )
    with pytest.raises(SameFileError, match="is also an input"):
        run(predict_cfg([f"ckpt={ckpt}", f"input={x}", f"output={x}"]))
    assert x.read_bytes() == before
    # a bad suffix is found before the checkpoint is even read
    with pytest.raises(ValueError, match=r"output .*p\.txt: unknown file type '\.txt'"):
        run(predict_cfg([f"ckpt={tmp_path / 'missing.pt'}", f"input={x}", f"output={tmp_path / 'p.txt'}"]))
    out = tmp_path / "p.csv"
    out.write_text("keep me\n")
    with pytest.raises(OutputExistsError, match="pass overwrite=true"):
        run(predict_cfg([f"ckpt={ckpt}", f"input={x}", f"output={out}"]))
    assert out.read_text() == "keep me\n"
    run(predict_cfg([f"ckpt={ckpt}", f"input={x}", f"output={out}", "overwrite=true"]))
    rows = list(csv.reader(out.open()))
    assert rows[0][:2] == ["B_x", "B_z"] and len(rows) == 3001
    with locked(out), pytest.raises(OutputBusyError, match="being written by another process"):
        run(predict_cfg([f"ckpt={ckpt}", f"input={x}", f"output={out}", "overwrite=true"]))
    assert leftovers(tmp_path) == []


def test_two_predict_commands_one_output(predict_files: dict[str, Path], tmp_path: Path) -> None:
    """Two real morphnet-predict runs with the same output: one writes it whole, the other is refused with
    one line (busy, or the file it finds exists) — never one file's head and the other's tail."""
    args = [f"ckpt={predict_files['ckpt']}", f"input={predict_files['csv']}", f"output={tmp_path / 'p.csv'}"]
    procs = [script("predict", [*args, f"hydra.run.dir={tmp_path / f'run{i}'}"], tmp_path) for i in range(2)]
    results = [finish(p) for p in procs]
    codes = sorted(rc for rc, _, _ in results)
    assert codes == [0, 1], [r[2][-2000:] for r in results]
    err = next(e for rc, _, e in results if rc == 1)
    assert re.search(
        r"being written by another process|exists; refusing to overwrite", one_line_error("predict", err)
    )
    rows = list(csv.reader((tmp_path / "p.csv").open()))
    assert len(rows) == 3001 and len({len(r) for r in rows}) == 1
    given = [r[1:] for r in csv.reader(predict_files["csv"].open())][1:]
    assert [r[:2] for r in rows[1:]] == given  # every row whole, in order
    assert leftovers(tmp_path) == []


# ------------------------------------------------------------------------------------------ train
@pytest.fixture(scope="module")
def train_files(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    base = tmp_path_factory.mktemp("train")
    files = {"data": base / "d.h5", "one": base / "one.h5", "empty": base / "empty.h5"}
    generate(make_cfg(files["data"], n_samples=256), echo=quiet)
    generate(make_cfg(files["one"], n_samples=1), echo=quiet)
    generate(
        make_cfg(files["empty"], n_samples=64, **{"solver.max_iter": 1, "filter.exclude_unconverged": True}),
        echo=quiet,
    )
    return files


def quick_train(overrides: list[str]) -> dict[str, Any]:
    from morphnet.learning.train import train

    with keep_threads():
        return train(
            train_config(["trainer.max_epochs=1", "model=mlp_small", "plots=false", *QUIET, *overrides])
        )


def test_training_on_too_few_samples_is_one_error(train_files: dict[str, Path], tmp_path: Path) -> None:
    with pytest.raises(ValueError, match=r"1 sample\) leaves 1 train / 0 validation / 0 test .*is empty"):
        quick_train([f"data.path={train_files['one']}", f"output_dir={tmp_path / 'a'}"])
    with pytest.raises(ValueError, match=r"data\.test_path: .*empty\.h5 has no usable test sample"):
        quick_train(
            [
                f"data.path={train_files['data']}",
                f"data.test_path={train_files['empty']}",
                "data.allow_mismatch=true",  # its solver stops after one iteration, so that none converges
                "data.split=[0.8,0.2]",
                f"output_dir={tmp_path / 'b'}",
            ]
        )
    assert not (tmp_path / "a").exists() and not (tmp_path / "b").exists()  # a failed run leaves no folder


def test_train_output_dir_of_another_run_is_refused(train_files: dict[str, Path], tmp_path: Path) -> None:
    out = tmp_path / "run"
    first = quick_train([f"data.path={train_files['data']}", f"output_dir={out}"])
    ckpt_dir = Path(first["surrogate"]).parent
    summary = strict_json(ckpt_dir / "summary.json")
    assert summary["surrogate"] == first["surrogate"]
    strict_json(ckpt_dir / "test_metrics.json")
    before = {p.name: p.read_bytes() for p in ckpt_dir.iterdir()}
    with pytest.raises(
        OutputExistsError, match=r"output_dir: .*holds another run's artefacts .*overwrite=true"
    ):
        quick_train([f"data.path={train_files['data']}", f"output_dir={out}", "seed=1"])
    assert {p.name: p.read_bytes() for p in ckpt_dir.iterdir()} == before
    with locked_dir(out), pytest.raises(OutputBusyError, match=r"output_dir: .*being written by another"):
        quick_train([f"data.path={train_files['data']}", f"output_dir={out}", "seed=1", "overwrite=true"])
    again = quick_train([f"data.path={train_files['data']}", f"output_dir={out}", "seed=1", "overwrite=true"])
    assert strict_json(Path(again["surrogate"]).parent / "summary.json")["output_dir"] == str(out)
    assert not (out / ".lock").exists()


def test_run_directories_are_unique_per_run() -> None:
    """Two runs started in the same second get two run directories (``<time>-<run id>``: a random token
    per process); an explicit hydra.run.dir is kept as given."""
    from morphnet.util.hydra import run_id

    other = run_python(
        "from morphnet.util.hydra import run_id; print(run_id())", check=True, timeout=120
    ).stdout.strip()
    assert re.fullmatch(r"[0-9a-f]{6}", other) and other != run_id()
    stamp = r"\d{4}-\d\d-\d\d_\d\d-\d\d-\d\d"
    with initialize_config_dir(config_dir=str(conf_dir()), version_base="1.3"):
        for app in (
            "train",
            "inverse",
            "trace",
            "measure",
            "generate",
            "merge",
            "predict",
            "solve",
            "classify",
        ):
            default = str(compose(app, return_hydra_config=True).hydra.run.dir)
            assert re.fullmatch(rf"outputs/{app}/(\w+/)?{stamp}-{run_id()}", default), (app, default)
            given = compose(app, overrides=["hydra.run.dir=mine"], return_hydra_config=True)
            assert given.hydra.run.dir == "mine"
        pipeline = compose("pipeline")
        assert re.fullmatch(rf"outputs/pipeline/mag3_planar/{stamp}-{run_id()}", str(pipeline.out))


# ------------------------------------------------------------------------------------------ inverse
def inverse_cfg(overrides: list[str]) -> Any:
    with initialize_config_dir(config_dir=str(conf_dir()), version_base="1.3"):
        return compose(
            "inverse",
            overrides=[
                "scene=tip_magnet_planar",
                "targets=[{joint: 20, direction: initial}]",
                "plot=false",
                *overrides,
            ],
        )


def test_inverse_run_directory_of_another_run_is_refused(tmp_path: Path, monkeypatch) -> None:
    from morphnet.cli.inverse import run

    monkeypatch.chdir(tmp_path)
    run(inverse_cfg(["options.n_starts=1"]))
    first = strict_json(tmp_path / "result.json")
    before = (tmp_path / "result.json").read_bytes(), (tmp_path / "u_star.npy").read_bytes()
    with pytest.raises(OutputExistsError, match=r"holds another run's results \(result\.json, u_star\.npy\)"):
        run(inverse_cfg(["options.n_starts=2"]))
    assert ((tmp_path / "result.json").read_bytes(), (tmp_path / "u_star.npy").read_bytes()) == before
    with (
        locked_dir(tmp_path),
        pytest.raises(OutputBusyError, match=r"run directory: .*being written by another"),
    ):
        run(inverse_cfg(["options.n_starts=2", "overwrite=true"]))
    run(inverse_cfg(["options.n_starts=2", "overwrite=true"]))
    assert strict_json(tmp_path / "result.json")["scene"] == first["scene"]
    assert leftovers(tmp_path) == [] and not (tmp_path / ".lock").exists()


# ------------------------------------------------------------------------------------------ trace, measure
def test_trace_and_measure_publish_under_the_run_directory_lock(tmp_path: Path, monkeypatch) -> None:
    from morphnet.cli import measure, trace

    monkeypatch.chdir(tmp_path)
    small = ["scene=tip_magnet_planar", "scene.robot.n_joints=6", "path.steps=8", "plot=false"]
    small.append("hysteresis.enabled=false")
    with initialize_config_dir(config_dir=str(conf_dir()), version_base="1.3"):
        cfg = compose("trace", overrides=small)
        again = compose("trace", overrides=[*small, "path=file", f"path.file={tmp_path / 'trace.h5'}"])
        z = np.linspace(0.0, 0.05, 12)
        (tmp_path / "p.csv").write_text("x,y,z\n" + "".join(f"0,0,{float(v)!r}\n" for v in z))
        mcfg = compose("measure", overrides=[f"input={tmp_path / 'p.csv'}", "noise=1e-4", "plot=false"])
    with locked_dir(tmp_path), pytest.raises(OutputBusyError, match=r"run directory: .*being written"):
        trace.run(cfg)
    assert not (tmp_path / "trace.h5").exists()
    trace.run(cfg)
    before = (tmp_path / "trace.h5").read_bytes()
    with pytest.raises(SameFileError, match=r"out: .*trace\.h5 is also an input"):
        trace.run(again)  # tracing a trace file's path into itself
    assert (tmp_path / "trace.h5").read_bytes() == before
    with pytest.raises(OutputExistsError, match=r"out: .*trace\.h5 exists; .*pass overwrite=true"):
        trace.run(cfg)  # a second trace into the same run directory
    assert (tmp_path / "trace.h5").read_bytes() == before
    with locked_dir(tmp_path), pytest.raises(OutputBusyError, match=r"run directory: .*being written"):
        measure.run(mcfg)
    assert not (tmp_path / "measure.json").exists()
    measure.run(mcfg)
    before = (tmp_path / "measure.json").read_bytes(), (tmp_path / "measure.h5").read_bytes()
    with pytest.raises(OutputExistsError, match=r"out: .*measure\.json exists; .*pass overwrite=true"):
        measure.run(mcfg)
    assert ((tmp_path / "measure.json").read_bytes(), (tmp_path / "measure.h5").read_bytes()) == before
    with initialize_config_dir(config_dir=str(conf_dir()), version_base="1.3"):
        trace.run(compose("trace", overrides=[*small, "overwrite=true"]))
        measure.run(
            compose(
                "measure",
                overrides=[f"input={tmp_path / 'p.csv'}", "noise=1e-4", "plot=false", "overwrite=true"],
            )
        )
    assert leftovers(tmp_path) == [] and not (tmp_path / ".lock").exists()


def test_reused_run_directory_keeps_the_earlier_runs_records(tmp_path: Path) -> None:
    """A second run in the same hydra.run.dir — here one refused for its existing output — moves the first
    run's .hydra/ records to .hydra/previous/<time>/ instead of overwriting them."""
    args = ["scene=tip_magnet_planar", "scene.robot.n_joints=6", "path.steps=4", "plot=false",
            "hysteresis.enabled=false", "hydra.run.dir=run"]  # fmt: skip
    code, _, err = finish(script("trace", [*args, "trace.max_iter=41"], tmp_path))
    assert code == 0, err
    first = (tmp_path / "run/.hydra/overrides.yaml").read_text()
    code, _, err = finish(script("trace", args, tmp_path))
    assert code == 1 and "exists; refusing to overwrite it" in one_line_error("trace", err)
    (kept,) = (tmp_path / "run/.hydra/previous").iterdir()
    assert (kept / "overrides.yaml").read_text() == first and (kept / "config.yaml").is_file()
    assert "trace.max_iter=41" not in (tmp_path / "run/.hydra/overrides.yaml").read_text()


# ------------------------------------------------------------------------------------------ solve, classify
def test_solve_and_classify_claim_their_run_directory(tmp_path: Path, monkeypatch) -> None:
    """The figure commands refuse an earlier run's figures without overwrite=true (before solving) and a
    second writer of the same run directory; figures are published atomically (no temporary files left)."""
    from morphnet.cli import classify, solve

    monkeypatch.chdir(tmp_path)
    with initialize_config_dir(config_dir=str(conf_dir()), version_base="1.3"):
        scfg = compose("solve", overrides=["n_samples=4", "scene.robot.n_joints=6"])
        ccfg = compose(
            "classify",
            overrides=[
                "grid.nx=5",
                "grid.ny=3",
                "n_shapes=3",
                "sphere.resolution=8",
                "scene.robot.n_joints=6",
            ],
        )
        s_again, c_again = (
            compose(app, overrides=[*args, "overwrite=true"])
            for app, args in (
                ("solve", ["n_samples=4", "scene.robot.n_joints=6"]),
                (
                    "classify",
                    ["grid.nx=5", "grid.ny=3", "n_shapes=3", "sphere.resolution=8", "scene.robot.n_joints=6"],
                ),
            )
        )
    with locked_dir(tmp_path), pytest.raises(OutputBusyError, match=r"run directory: .*being written"):
        solve.run(scfg)
    solve.run(scfg)
    before = (tmp_path / "shapes.png").read_bytes()
    with pytest.raises(OutputExistsError, match=r"holds another run's results \(shapes\.png\)"):
        solve.run(scfg)
    assert (tmp_path / "shapes.png").read_bytes() == before
    solve.run(s_again)
    classify.run(ccfg)
    with pytest.raises(OutputExistsError, match=r"holds another run's results \(class_map_distal\.png, "):
        classify.run(ccfg)
    classify.run(c_again)
    assert leftovers(tmp_path) == [] and not (tmp_path / ".lock").exists()
