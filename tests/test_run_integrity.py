"""A run folder is one consistent thing: a run killed between two output files leaves no controller to rebuild,
a second run into a held folder is refused, tampered or inconsistent files are refused naming the file and the
field, a value file holding NaN is refused, an empty adversary list is never a passed check, a chained value's
dependency is checked by its fingerprint, and a dead writer's temporaries are cleared."""

from __future__ import annotations

import json
import math
import os
import shutil
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
import torch
from hydra import compose, initialize_config_dir
from train_configs import compose_train

from neural_ras.certification.gate import falsification_gate
from neural_ras.certification.runs import RASRun, certificate
from neural_ras.configs import config_dir
from neural_ras.controller import ACSController
from neural_ras.controller_spec import certified_draws
from neural_ras.grid.settings import SolverSettings
from neural_ras.grid.value_function import GridValueFunction
from neural_ras.ground_truth import compute_problem_values, solve_value
from neural_ras.io import atomic_path, check_writable, save_npz_atomic
from neural_ras.problem import load_problem
from neural_ras.propagation import propagate
from neural_ras.run_folder import MANIFEST, file_digest, output_lock
from neural_ras.workflows.ras import run_ras
from neural_ras.workflows.train_checks import check_config

pytestmark = pytest.mark.usefixtures("one_thread")
CART = ["problem=cart1d", "grid.shape=[41]", "solver.accuracy=medium", "plot=false", "runtime.threads=1"]


def _ras_cfg(grid_dir: Path, out: Path, *overrides: str):
    with initialize_config_dir(version_base="1.3", config_dir=str(config_dir())):
        return compose(config_name="ras", overrides=[*CART, f"grid_dir={grid_dir}", f"output_dir={out}", *overrides])


@pytest.fixture(scope="module")
def cart_run(tmp_path_factory) -> Path:
    """A complete cart1d run (21 candidates, uniform sampling, 3 draws) and its grid folder beside it."""
    root = tmp_path_factory.mktemp("cart")
    run_ras(_ras_cfg(root / "grid", root / "ras", "candidates.shape=[21]", "ras.sampling=uniform", "ras.draws=3"))
    return root


@pytest.fixture()
def run_copy(cart_run, tmp_path) -> Path:
    shutil.copytree(cart_run, tmp_path / "cart")
    return tmp_path / "cart"


def _env() -> dict:
    env = {**os.environ, "MPLBACKEND": "Agg", "OMP_NUM_THREADS": "1"}
    env.pop("HYDRA_FULL_ERROR", None)
    return env


KILLED_RUN = textwrap.dedent("""
    import os, sys
    from pathlib import Path
    from hydra import compose, initialize_config_dir
    from neural_ras.configs import config_dir
    from neural_ras.workflows.config_store import register
    from neural_ras.workflows.ras import run_ras

    real = os.replace
    def replace(src, dst):  # the unit's moves go from the staging folder into the output folder
        real(src, dst)
        if Path(src).parent != Path(dst).parent:
            os._exit(137)  # killed like kill -9 once the first output file is in place
    os.replace = replace
    register()
    with initialize_config_dir(version_base="1.3", config_dir=str(config_dir())):
        cfg = compose(config_name="ras", overrides=sys.argv[1:])
    run_ras(cfg)
""")


def test_a_run_killed_between_two_output_files_leaves_no_controller(run_copy) -> None:
    out = run_copy / "ras"
    args = [*CART, f"grid_dir={run_copy / 'grid'}", f"output_dir={out}", "candidates.shape=[31]"]
    res = subprocess.run([sys.executable, "-c", KILLED_RUN, *args], env=_env(), capture_output=True, text=True,
                         timeout=300)
    assert res.returncode == 137, res.stderr[-2000:]
    spec, report = (json.loads((out / name).read_text()) for name in ("controller.json", "report.json"))
    assert spec["run_id"] != report["run_id"]  # the new run's controller.json beside the old run's other files
    assert not (out / MANIFEST).exists()
    for reader in (ACSController.from_ras_run, certified_draws):
        with pytest.raises(ValueError, match=r"holds no complete run: manifest\.json is missing"):
            reader(out)
    run_ras(_ras_cfg(run_copy / "grid", out, "candidates.shape=[31]"))  # the next run makes the folder whole
    assert ACSController.from_ras_run(out).keys_for(certified_draws(out)[0]).numel() > 0
    assert not list(out.glob(".run.*.staging")), "the dead writer's staging folder is removed"


def test_a_second_run_into_a_held_folder_is_refused_and_writes_nothing(run_copy) -> None:
    out = run_copy / "ras"
    cmd = [sys.executable, "-m", "neural_ras.cli.ras", *CART, f"grid_dir={run_copy / 'grid'}", f"output_dir={out}",
           "candidates.shape=[21]"]
    with output_lock(out, "the test"):
        before = {p.relative_to(out): p.stat().st_mtime_ns for p in out.rglob("*")}
        res = subprocess.run(cmd, env=_env(), capture_output=True, text=True, timeout=300)
        after = {p.relative_to(out): p.stat().st_mtime_ns for p in out.rglob("*")}
    assert res.returncode == 2, res.stderr[-2000:]
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("neural-ras-ras: error: output_dir "), res.stderr
    assert f"lock file {out / '.neural-ras.lock'}" in lines[0] and f"pid {os.getpid()}, the test" in lines[0]
    assert after == before, "no .hydra/, no ras.log, no output of the refused run"


def _redigest(folder: Path, name: str) -> None:
    """Record ``name``'s new digest in the manifest (a tamperer who also edits the manifest)."""
    manifest = json.loads((folder / MANIFEST).read_text())
    manifest["files"][name] = file_digest(folder / name)
    (folder / MANIFEST).write_text(json.dumps(manifest))


def _edit_spec(folder: Path, edit) -> None:
    data = json.loads((folder / "controller.json").read_text())
    edit(data)
    (folder / "controller.json").write_text(json.dumps(data))


SPEC_EDITS = [
    (lambda d: d.update(im_level=1e9), False, r"controller\.json does not match its SHA-256 digest"),
    (lambda d: d.update(im_level=1e9), True, r"report\.json: im_level is .*, where controller\.json"),
    (lambda d: d.update(im_level=math.nan), True, r"controller\.json: im_level must be a finite number, got nan"),
    (lambda d: d.update(im_level="abc"), True, r"controller\.json: im_level must be a finite number, got 'abc'"),
    (lambda d: d["settings"].update(delta=0.5), True, r"report\.json: settings is .*'delta': 0\.5"),
    (lambda d: d["settings"].pop("acs"), True, r"controller\.json: settings do not parse: acs is missing"),
    (lambda d: d["settings"].update(bogus=1), True, r"controller\.json: settings do not parse: bogus is not a"),
    (lambda d: d.pop("mode"), True, r"controller\.json: mode is missing"),
    (lambda d: d.update(run_id="another"), True, r"controller\.json: run_id is 'another', not the manifest's"),
]


@pytest.mark.parametrize(("edit", "redigest", "match"), SPEC_EDITS)
def test_a_tampered_controller_json_is_refused_naming_the_field(run_copy, edit, redigest, match) -> None:
    out = run_copy / "ras"
    _edit_spec(out, edit)
    if redigest:
        _redigest(out, "controller.json")
    with pytest.raises(ValueError, match=match):
        ACSController.from_ras_run(out)


def test_a_ras_npz_whose_mask_contradicts_its_reasons_is_refused(run_copy) -> None:
    out = run_copy / "ras"
    controller = ACSController.from_ras_run(out)  # the untouched run loads
    with np.load(out / "ras.npz") as data:
        arrays = {key: data[key] for key in data.files}
    removed = int(np.flatnonzero(arrays["reason"] == 1)[0])  # EMPTY_ACS
    assert controller.keys_for(torch.from_numpy(arrays["states"][arrays["accepted"]])).numel() > 0
    arrays["accepted"][removed] = True
    arrays["draw"][removed] = 0
    save_npz_atomic(out / "ras.npz", **arrays)
    with pytest.raises(ValueError, match=r"ras\.npz does not match its SHA-256 digest"):
        certified_draws(out)
    _redigest(out, "ras.npz")
    with pytest.raises(ValueError, match=rf"ras\.npz: accepted contradicts reason at 1 states \(e\.g\. row {removed}: "
                                         r"accepted True, reason EMPTY_ACS\)"):
        ACSController.from_ras_run(out)


def test_a_value_file_holding_nan_is_refused(run_copy) -> None:
    path = run_copy / "grid" / "reach_1.npz"
    vf = GridValueFunction.load(path)
    values = vf.values.clone()
    values.view(-1)[::3] = math.nan  # a third of the nodes, the fingerprint untouched
    GridValueFunction(vf.grid, values, vf.times, vf.kind, vf.meta).save(path)
    with pytest.raises(ValueError, match=r"reach_1\.npz: values holds \d+ of \d+ entries that are not finite"):
        GridValueFunction.load(path)
    with pytest.raises(ValueError, match=r"reach_1\.npz: values holds"):
        run_ras(_ras_cfg(run_copy / "grid", run_copy / "again", "candidates.shape=[21]"))
    assert not (run_copy / "again" / "report.json").exists()


def test_an_empty_adversary_list_is_refused_and_never_listed_as_passed(tmp_path) -> None:
    cfg = _ras_cfg(tmp_path / "grid", tmp_path / "ras", "problem=cart1d_disturbed", "gate.adversaries=[]")
    with pytest.raises(ValueError, match=r"gate\.adversaries=\[\] re-runs the accepted set under no adversary"):
        run_ras(cfg)
    assert not (tmp_path / "grid").exists() and not (tmp_path / "ras").exists(), "refused before any solve"
    problem = load_problem("cart1d", {"shape": [41]})  # no disturbance input: the gate has no adversary to run
    values = compute_problem_values(problem, SolverSettings(accuracy="medium"))
    result = propagate(problem, values, torch.linspace(-1.0, 1.0, 21, dtype=torch.float64).unsqueeze(-1))
    gated, report = falsification_gate(problem, values, result)
    assert report.adversaries == []
    made = certificate(RASRun(gated, values, values, problem), report)
    assert not any("adversar" in line for line in made["passed"])
    assert any("no adversary" in line for line in made["not_checked"])


@pytest.fixture(scope="module")
def disturbed_finish(tmp_path_factory) -> Path:
    """cart1d_disturbed's rclvf and finish (the values chain_2 and finish are chained to) on 81 nodes."""
    folder = tmp_path_factory.mktemp("chained")
    problem = load_problem("cart1d_disturbed", {"shape": [81]})
    settings = SolverSettings()
    rclvf = solve_value(problem, "rclvf", settings)
    rclvf.save(folder / "rclvf.npz")
    solve_value(problem, "finish", settings, dependencies={"rclvf": rclvf}).save(folder / "finish.npz")
    return folder


TRAIN = ["problem=cart1d_disturbed", "model.width=16", "model.depth=2", "sampler.batch_size=64",
         "validation.reference=none", "plot=false", "trainer.max_steps=20", "problem.grid.shape=[101]"]


@pytest.mark.parametrize(("value", "change", "match"), [
    ("finish", "problem.dynamics.params.disturbance_bound=0.1", r"rclvf\.npz was solved from other inputs .*dynamics"),
    ("chain_2", "problem.reach_times=[0.0,0.5,1.2]", r"finish\.npz was solved from other inputs .*window"),
])
def test_a_chained_value_is_trained_only_on_its_own_dependency(disturbed_finish, tmp_path, value, change, match):
    base = [*TRAIN, f"value={value}", f"value_settings.chained_to={disturbed_finish}", f"output_dir={tmp_path}"]
    assert check_config(compose_train(base)) == [value]  # another grid is fine: the target is read at its nodes
    with pytest.raises(ValueError, match=match):
        check_config(compose_train([*base, change]))


DEAD_WRITER = textwrap.dedent("""
    import sys, time
    from neural_ras.io import atomic_path
    with atomic_path(sys.argv[1]) as tmp:
        tmp.write_bytes(b"x" * 1_000_000)
        print(tmp, flush=True)
        time.sleep(120)
""")


def test_a_dead_writers_temporary_is_removed_and_a_live_ones_kept(tmp_path) -> None:
    target = tmp_path / "reach_1.npz"
    writer = subprocess.Popen([sys.executable, "-c", DEAD_WRITER, str(target)], stdout=subprocess.PIPE, text=True,
                              env=_env())
    temp = Path(writer.stdout.readline().strip())
    assert temp.is_file() and temp.stat().st_size == 1_000_000 and f".{writer.pid}-" in temp.name
    check_writable(tmp_path, "output_dir")
    assert temp.is_file(), "a live writer's temporary is kept"
    writer.send_signal(signal.SIGKILL)
    writer.wait()
    writer.stdout.close()
    with atomic_path(tmp_path / "summary.json") as mine:  # this process is writing one now
        check_writable(tmp_path, "output_dir")  # an immediate rerun: the dead writer's 1 MB temporary goes
        assert not temp.exists() and mine.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["summary.json"]
