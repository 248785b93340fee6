"""Lockboxes (perception.lockbox): generated once with a marker and recorded digests, scored once with the final
checkpoints, refused when altered, and refused by perception.evaluate.

One tiny lockbox (3 drops of cube_30cm_ideal from the `tests` block: the realistic preset would take 15 s a drop) is
generated per module into a temporary folder with a test-only registry; each test that changes state works on a copy
of the folder and the registry.
"""
from __future__ import annotations

import hashlib
import json
import shutil

import pytest

from perception import evaluate, lockbox
from perception.data.format import DROP_KEYS, DROPS_DIR, MANIFEST_NAME, read_drop_file, write_drop_file
from perception.learning.checkpoint import save_checkpoint
from perception.models.b1 import B1

SPECS = {"tiny": lockbox.LockboxSpec("tiny", "cube_30cm_ideal", "tests", 3, preset="ideal"),
         "other": lockbox.LockboxSpec("other", "cube_30cm_ideal", "tests", 3, preset="ideal")}


def _run(argv, registry, capsys):
    rc = lockbox.main(argv, registry=registry, specs=SPECS)
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.startswith("error:")]
    return rc, err


@pytest.fixture(scope="module")
def made(tmp_path_factory):
    """(lockbox folder, registry path) after `generate tiny`."""
    root = tmp_path_factory.mktemp("lockbox")
    registry = root / "lockbox.json"
    entry = lockbox.generate_lockbox("tiny", root / "tiny", workers=1, registry=registry, specs=SPECS,
                                     progress=False, log=lambda msg: None)
    assert entry["generated"]["count"] == 3
    return root / "tiny", registry


@pytest.fixture
def fresh(made, tmp_path):
    """A copy of the lockbox folder and of its registry (state: generated, not scored)."""
    folder, registry = made
    copy = tmp_path / "tiny"
    shutil.copytree(folder, copy)
    reg = tmp_path / "lockbox.json"
    shutil.copy(registry, reg)
    return copy, reg


@pytest.fixture(scope="module")
def ckpts(tmp_path_factory):
    out = tmp_path_factory.mktemp("lockbox_ckpts")
    save_checkpoint(out / "multimodal.pt", B1(velocity_points=4))    # a stand-in: the p-value path runs
    return out


def _score(folder, registry, ckpts, report, capsys, final=True):
    argv = ["score", "tiny", "--data", str(folder), "--checkpoints", str(ckpts), "--report", str(report), "--quiet"]
    return _run(argv + (["--final"] if final else []), registry, capsys)


def test_generate_marks_and_records(made, capsys):
    folder, registry = made
    manifest = json.loads((folder / MANIFEST_NAME).read_text())
    assert manifest["lockbox"]["name"] == "tiny" and manifest["lockbox"]["seed_block"] == "tests"
    assert manifest["base_seed"] == 70000 and manifest["count"] == 3
    gen = json.loads(registry.read_text())["lockboxes"]["tiny"]["generated"]
    # the recorded digests are those of the bytes on disk, computed independently here
    assert gen["manifest_sha256"] == hashlib.sha256((folder / MANIFEST_NAME).read_bytes()).hexdigest()
    assert gen["content_sha256"] == lockbox.dataset_digests(folder)["content_sha256"]
    assert gen["base_seed"] == 70000 and 70000 <= gen["last_seed"] < 80000
    # generated once: a second generate is refused, and the registry is left as it was
    before = registry.read_bytes()
    rc, err = _run(["generate", "tiny", "--out", str(folder.parent / "again"), "--quiet"], registry, capsys)
    assert rc == 2 and len(err) == 1 and "generated once" in err[0]
    assert registry.read_bytes() == before and not (folder.parent / "again").exists()


def test_a_record_written_while_a_lockbox_generates_is_kept(made, tmp_path, monkeypatch):
    """Another lockbox scored while this one was being generated (hours, on the real ones): both records stay."""
    folder, registry = made
    reg = tmp_path / "lockbox.json"
    shutil.copy(registry, reg)
    import datagen.generate

    real_generate = datagen.generate.generate

    def generate_while_another_is_scored(*args, **kwargs):
        r = lockbox.read_registry(reg)
        r["lockboxes"]["tiny"]["scored"] = {"state": "complete", "utc": "meanwhile"}
        lockbox.write_registry(r, reg)
        return real_generate(*args, **kwargs)

    monkeypatch.setattr("datagen.generate.generate", generate_while_another_is_scored)
    lockbox.generate_lockbox("other", tmp_path / "other", workers=1, registry=reg, specs=SPECS, progress=False,
                             log=lambda msg: None)
    after = lockbox.read_registry(reg)["lockboxes"]
    assert after["tiny"]["scored"] == {"state": "complete", "utc": "meanwhile"}
    assert after["other"]["generated"]["count"] == 3 and after["other"]["scored"] is None


def test_a_plain_generate_cannot_extend_a_lockbox(made):
    from datagen.generate import GenerationConflict, generate

    folder, _ = made
    with pytest.raises(GenerationConflict, match="lockbox marker"):
        generate("cube_30cm_ideal", 4, 70000, folder, workers=1, progress=False, log=lambda msg: None)


def test_evaluate_refuses_a_lockbox(made, ckpts, tmp_path, capsys):
    folder, _ = made
    rc = evaluate.main(["--data", str(folder), "--checkpoints", str(ckpts), "--report", str(tmp_path / "r.json"),
                        "--split", "all", "--quiet"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "lockbox 'tiny'" in err[0] and "perception.lockbox score" in err[0]
    assert not (tmp_path / "r.json").exists()


def test_robustness_and_finetune_refuse_a_lockbox(made, ckpts, tmp_path, capsys):
    """Every reader but `score` refuses a lockbox (evaluate above): robustness, finetune and train."""
    from perception import finetune, train
    from perception.robustness.__main__ import main as robustness_main

    folder, _ = made
    runs = (lambda: robustness_main(["--data", str(folder), "--checkpoints", str(ckpts), "--report",
                                     str(tmp_path / "r.json"), "--quiet"]),
            lambda: finetune.main(["--data", str(folder), "--checkpoints", str(ckpts), "--folds", "2", "--report",
                                   str(tmp_path / "f.json")]),
            lambda: train.main(["--data", str(folder), "--model", "b3", "--out", str(tmp_path / "t.pt")]))
    for run in runs:
        rc = run()
        err = capsys.readouterr().err.strip().splitlines()
        assert rc == 2 and len(err) == 1 and "lockbox 'tiny'" in err[0], err
    assert not any((tmp_path / name).exists() for name in ("r.json", "f.json", "t.pt"))


def test_score_once(fresh, ckpts, tmp_path, capsys):
    folder, registry = fresh
    # without --final: refused, nothing recorded
    rc, err = _score(folder, registry, ckpts, tmp_path / "r.json", capsys, final=False)
    assert rc == 2 and len(err) == 1 and "--final" in err[0]
    assert json.loads(registry.read_text())["lockboxes"]["tiny"]["scored"] is None
    # the first scoring
    rc, err = _score(folder, registry, ckpts, tmp_path / "r.json", capsys)
    assert rc == 0 and err == []
    rep = json.loads((tmp_path / "r.json").read_text())
    digest = hashlib.sha256((ckpts / "multimodal.pt").read_bytes()).hexdigest()
    assert rep["lockbox"] == "tiny" and rep["checkpoints"] == {"multimodal.pt": digest}
    assert list(rep["models"]) == ["multimodal", "b1"] and rep["models"]["b1"]["n"] == 3
    scored = json.loads(registry.read_text())["lockboxes"]["tiny"]["scored"]
    assert scored["state"] == "complete" and scored["checkpoints"] == {"multimodal.pt": digest}
    assert scored["result"] == {k: rep[k] for k in ("view_height_m", "models")}
    # the figures are the plain evaluation's on the same drops (the lockbox adds no scoring of its own)
    from perception.data.observation import ObservationDataset

    ds = ObservationDataset(folder)
    models = evaluate.load_models(evaluate.find_checkpoints(ckpts))
    plain = evaluate.evaluate(ds, models, *evaluate.scoring_settings(ds), progress=False)["report"]
    assert rep["models"]["b1"]["tde_cm_mean"] == pytest.approx(plain["models"]["b1"]["tde_cm_mean"], rel=1e-12)
    assert (folder / lockbox.SCORED_FILE).is_file()
    # the second: refused by the registry ...
    rc, err = _score(folder, registry, ckpts, tmp_path / "r2.json", capsys)
    assert rc == 2 and len(err) == 1 and "scored once" in err[0] and not (tmp_path / "r2.json").exists()
    # ... and by the folder's own record, even with the registry's record gone
    reg = json.loads(registry.read_text())
    reg["lockboxes"]["tiny"]["scored"] = None
    registry.write_text(json.dumps(reg))
    rc, err = _score(folder, registry, ckpts, tmp_path / "r2.json", capsys)
    assert rc == 2 and len(err) == 1 and "scored already" in err[0]


def test_an_unfinished_attempt_repeats_only_with_the_same_checkpoints(fresh, ckpts, tmp_path, capsys):
    folder, registry = fresh
    reg = json.loads(registry.read_text())
    reg["lockboxes"]["tiny"]["scored"] = {"state": "started", "utc": "2026-12-18T00:00:00Z",
                                          "checkpoints": {"multimodal.pt": "0" * 64}}
    registry.write_text(json.dumps(reg))
    rc, err = _score(folder, registry, ckpts, tmp_path / "r.json", capsys)
    assert rc == 2 and len(err) == 1 and "did not finish" in err[0]
    digest = hashlib.sha256((ckpts / "multimodal.pt").read_bytes()).hexdigest()
    reg["lockboxes"]["tiny"]["scored"]["checkpoints"] = {"multimodal.pt": digest}
    registry.write_text(json.dumps(reg))
    rc, err = _score(folder, registry, ckpts, tmp_path / "r.json", capsys)
    assert rc == 0 and err == []


def test_a_tampered_manifest_is_refused(fresh, ckpts, tmp_path, capsys):
    folder, registry = fresh
    m = json.loads((folder / MANIFEST_NAME).read_text())
    m["summary"]["attempted"] += 1
    (folder / MANIFEST_NAME).write_text(json.dumps(m, indent=2) + "\n")
    rc, err = _score(folder, registry, ckpts, tmp_path / "r.json", capsys)
    assert rc == 2 and len(err) == 1 and "manifest's digest" in err[0]
    assert json.loads(registry.read_text())["lockboxes"]["tiny"]["scored"] is None


def test_a_drop_rewritten_with_a_valid_checksum_is_refused(fresh, ckpts, tmp_path, capsys):
    folder, registry = fresh
    path = min((folder / DROPS_DIR).glob("drop_*.npz"))
    data = read_drop_file(path)
    data["end_xy_m"] = data["end_xy_m"] + 0.01          # a moved truth, checksum recomputed by the writer
    write_drop_file(path, {k: data[k] for k in DROP_KEYS})
    rc, err = _score(folder, registry, ckpts, tmp_path / "r.json", capsys)
    assert rc == 2 and len(err) == 1 and "content digest" in err[0]


def test_another_lockbox_folder_and_unknown_names(fresh, ckpts, tmp_path, capsys):
    folder, registry = fresh
    reg = json.loads(registry.read_text())
    reg["lockboxes"]["other"] = reg["lockboxes"]["tiny"]
    registry.write_text(json.dumps(reg))
    argv = ["score", "other", "--data", str(folder), "--checkpoints", str(ckpts), "--report",
            str(tmp_path / "r.json"), "--final", "--quiet"]
    rc, err = _run(argv, registry, capsys)
    assert rc == 2 and len(err) == 1 and "not the lockbox 'other'" in err[0]
    rc, err = _run(["score", "nope", "--checkpoints", str(ckpts), "--report", str(tmp_path / "r.json"), "--final"],
                   registry, capsys)
    assert rc == 2 and len(err) == 1 and "no lockbox 'nope'; lockboxes: tiny, other" in err[0]


def test_a_changed_sensors_section_is_refused(fresh, ckpts, tmp_path, capsys):
    folder, registry = fresh
    # the same lockbox, its scenario now the realistic cube_30cm: the drops were simulated with other sensors
    specs = {"tiny": lockbox.LockboxSpec("tiny", "cube_30cm", "tests", 3, preset="ideal")}
    argv = ["score", "tiny", "--data", str(folder), "--checkpoints", str(ckpts), "--report",
            str(tmp_path / "r.json"), "--final", "--quiet"]
    rc = lockbox.main(argv, registry=registry, specs=specs)
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "sensors section changed" in err[0] and "preset" in err[0]
    assert json.loads(registry.read_text())["lockboxes"]["tiny"]["scored"] is None


def test_the_preset_must_be_the_specs(tmp_path, capsys):
    specs = {"real": lockbox.LockboxSpec("real", "cube_30cm_ideal", "tests", 3)}     # needs realistic
    rc = lockbox.main(["generate", "real", "--out", str(tmp_path / "real"), "--quiet"],
                      registry=tmp_path / "lockbox.json", specs=specs)
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "preset 'ideal'" in err[0] and "needs 'realistic'" in err[0]
    assert not (tmp_path / "real").exists() and not (tmp_path / "lockbox.json").exists()


def test_the_project_lockboxes_follow_the_seed_registry():
    from rig.seeds import block

    # one per scenario, then further cube_30cm ones for models trained after the earlier ones were scored
    assert set(lockbox.LOCKBOXES) == {"cube_30cm", "cube_35cm", "prism_30cm", "cube_30cm_2", "cube_30cm_3"}
    for name, spec in lockbox.LOCKBOXES.items():
        b = block(spec.block)
        k = name.rsplit("_", 1)[-1] if name.startswith(f"{spec.scenario}_") else ""
        expected = f"lockbox{k}_{spec.scenario}" if k else f"lockbox_{name}"
        assert b.kind == "lockbox" and spec.block == expected and spec.preset == "realistic"
        # the scenario the lockbox is simulated from is the bundled realistic one
        text = (lockbox.ROOT / "scenarios" / f"{spec.scenario}.yaml").read_text()
        assert "preset: realistic" in text
    reg = lockbox.read_registry()          # the committed registry reads, and holds only known lockboxes
    assert set(reg["lockboxes"]) <= set(lockbox.LOCKBOXES)


@pytest.mark.parametrize("sub", [None, "status", "generate", "score"])
def test_help_is_light_and_gives_every_default(sub):
    from tests.test_cli_help import _check, _help

    args = ["--help"] if sub is None else [sub, "--help"]
    _check(_help("perception.lockbox", args), f"perception.lockbox {sub or ''}")
