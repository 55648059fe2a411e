"""The training loop: overfitting, exact resume, fine-tuning, files written, settings checks."""

from __future__ import annotations

import json
import shutil

import pytest
import torch

from kosnet.errors import DataError
from kosnet.model import load_weights
from kosnet.train import TrainConfig, TrainConfigError, train
from kosnet.train.checkpoint import load_checkpoint
from kosnet.train.data import ResumableSampler, SeededSamples, sample_seed

from .synthetic import SyntheticKosDataset


def _log(out) -> list[dict]:
    return [json.loads(line) for line in (out / "log.jsonl").read_text().splitlines()]


def test_tiny_overfit(tmp_path):
    data = SyntheticKosDataset(4, (32, 32), "kosnet-kp2")
    config = TrainConfig(steps=40, batch_size=4, precision="fp32", lr_decay_every_steps=10_000)
    result = train(config, data, tmp_path, progress=False)
    log = _log(tmp_path)
    assert len(log) == 40 and [r["step"] for r in log] == list(range(1, 41))
    first, last = log[0]["loss"], sum(r["loss"] for r in log[-5:]) / 5
    assert last <= first / 10, (first, last)
    # Not only "predict zeros": the keypoint maps beat the all-zero prediction tenfold.
    zero = sum(data[i]["keypoints"].pow(2).mean() for i in range(4)).item() / 4 * 3  # 3 stages
    assert log[-1]["losses"]["keypoints"] <= zero / 10
    assert result.metrics["steps"] == 40 and set(result.metrics["final_losses"]) == set(log[0]["losses"])
    for record in log:
        assert record["images_per_s"] > 0 and record["lr"] == pytest.approx(0.0016)


@pytest.mark.parametrize("precision", ["fp32", "bf16"])
def test_resume_matches_straight_run(tmp_path, precision):
    # 6 samples, batch 2: 3 steps per epoch, so the stop (step 4) lands mid-epoch; the learning
    # rate decays every 2 steps; the augmentation draws from the global RNG.
    data = SyntheticKosDataset(6, (32, 32), "kosnet-kp2", augment=True)
    base = dict(batch_size=2, precision=precision, lr_decay_every_steps=2, checkpoint_every=3)
    straight = train(TrainConfig(steps=8, **base), data, tmp_path / "a", progress=False)
    train(TrainConfig(steps=4, **base), data, tmp_path / "b", progress=False)
    resumed = train(TrainConfig(steps=8, **base), data, tmp_path / "b", progress=False)
    assert resumed.start_step == 4 and resumed.step == 8
    a, b = straight.model.state_dict(), resumed.model.state_dict()
    for key in a:
        assert torch.allclose(a[key].float(), b[key].float(), atol=1e-5, rtol=0), key
    la, lb = _log(tmp_path / "a"), _log(tmp_path / "b")
    assert [r["step"] for r in lb] == list(range(1, 9))
    for ra, rb in zip(la, lb, strict=True):
        assert ra["loss"] == pytest.approx(rb["loss"], abs=1e-5) and ra["lr"] == rb["lr"]
    # The saved weights are the resumed model's.
    loaded, meta = load_weights(tmp_path / "b" / "model.safetensors")
    assert meta["metrics"]["steps"] == 8
    assert torch.equal(
        loaded.state_dict()["stages.azimuth.1.body.0.weight"], b["stages.azimuth.1.body.0.weight"]
    )


def test_snapshots_are_the_weights_of_a_run_stopped_at_their_step(tmp_path):
    # A learning curve's checkpoints: the snapshot at step 4 of an 8-step run holds the same weights
    # as a 4-step run (the schedule is by step), and a resumed run keeps the snapshots it has.
    data = SyntheticKosDataset(6, (32, 32), "kosnet-kp2", augment=True)
    base = dict(batch_size=2, precision="fp32", lr_decay_every_steps=2, checkpoint_every=3)
    train(TrainConfig(steps=6, **base), data, tmp_path / "a", progress=False, snapshot_every=4)
    short = train(TrainConfig(steps=4, **base), data, tmp_path / "b", progress=False)
    snapshot, meta = load_weights(tmp_path / "a" / "model_step000004.safetensors")
    assert meta["metrics"]["steps"] == 4 and meta["metrics"]["images"] == 8
    assert sorted(f.name for f in (tmp_path / "a").glob("model_step*")) == [
        "model_step000004.json", "model_step000004.safetensors"
    ]  # none at the last step: that is model.safetensors
    ours, theirs = snapshot.state_dict(), short.model.state_dict()
    for key in theirs:
        assert torch.allclose(ours[key].float(), theirs[key].float(), atol=1e-5, rtol=0), key
    resumed = train(TrainConfig(steps=9, **base), data, tmp_path / "a", progress=False, snapshot_every=4)
    assert resumed.start_step == 6
    assert sorted(f.name for f in (tmp_path / "a").glob("model_step*.safetensors")) == [
        "model_step000004.safetensors", "model_step000008.safetensors"
    ]


def test_snapshot_every_must_be_positive(tmp_path):
    data = SyntheticKosDataset(2, (32, 32), "dope")
    config = TrainConfig(arch="dope", steps=1, batch_size=2, precision="fp32")
    for bad in (0, -2, 1.5, True):
        with pytest.raises(TrainConfigError, match="snapshot_every"):
            train(config, data, tmp_path, progress=False, snapshot_every=bad)


def test_interrupted_log_lines_are_dropped_on_resume(tmp_path):
    data = SyntheticKosDataset(4, (32, 32), "dope")
    config = TrainConfig(arch="dope", steps=2, batch_size=2, precision="fp32")
    train(config, data, tmp_path, progress=False)
    with open(tmp_path / "log.jsonl", "a") as f:  # lines a crashed run wrote after its checkpoint
        f.write(json.dumps({"step": 3, "loss": 0.0}) + "\n" + '{"step": 4, "lo')
    train(TrainConfig(arch="dope", steps=3, batch_size=2, precision="fp32"), data, tmp_path, progress=False)
    assert [r["step"] for r in _log(tmp_path)] == [1, 2, 3]


def test_resume_with_other_settings_is_refused(tmp_path):
    data = SyntheticKosDataset(4, (32, 32), "kosnet-kp2")
    train(TrainConfig(steps=1, batch_size=2, precision="fp32"), data, tmp_path, progress=False)
    with pytest.raises(TrainConfigError) as err:
        train(TrainConfig(steps=2, batch_size=4, precision="fp32"), data, tmp_path, progress=False)
    assert err.value.field == "batch_size" and "new --out" in str(err.value)


def test_resume_on_other_samples_is_refused_naming_the_data_setting(tmp_path, request):
    from kosnet.data.augment import AugmentConfig
    from kosnet.data.dataset import BopKosDataset
    from kosnet.data.generator import render_scratch_dataset

    root = render_scratch_dataset(("mug",), scenes=1, images_per_scene=2, split="train")
    request.addfinalizer(lambda: shutil.rmtree(root, ignore_errors=True))

    def data(**kw):
        kw = {"input_size": (32, 32), "uncertainty": "spike", **kw}
        return BopKosDataset(root, arch="kosnet-kp2", **kw)

    run = tmp_path / "run"
    train(TrainConfig(steps=1, batch_size=2, precision="fp32"), data(), run, progress=False)
    assert load_checkpoint(run / "checkpoint.pt")["data"] == data().identity()
    for kw, field in (
        ({"input_size": (40, 40)}, "data.input_size"),
        ({"augment": False}, "data.augment"),
        ({"augment": AugmentConfig(blur_sigma_range=(0.1, 0.64))}, "data.augment.blur_sigma_range"),
        ({"min_visib_fract": 0.3}, "data.min_visib_fract"),
    ):
        with pytest.raises(TrainConfigError) as err:
            train(TrainConfig(steps=2, batch_size=2, precision="fp32"), data(**kw), run, progress=False)
        assert err.value.field == field and "new --out" in str(err.value)
    result = train(TrainConfig(steps=2, batch_size=2, precision="fp32"), data(), run, progress=False)
    assert result.start_step == 1 and result.step == 2


def test_init_fine_tunes_from_trained_weights(tmp_path):
    data = SyntheticKosDataset(4, (32, 32), "kosnet-kp2")
    first = train(
        TrainConfig(steps=3, batch_size=2, precision="fp32"), data, tmp_path / "synthetic", progress=False
    )
    weights = tmp_path / "synthetic" / "model.safetensors"
    tuned = train(
        TrainConfig(steps=1, batch_size=2, precision="fp32", lr=1e-12, init=str(weights)),
        data,
        tmp_path / "real",
        progress=False,
    )
    a, b = first.model.state_dict(), tuned.model.state_dict()
    for key, value in a.items():
        if value.is_floating_point() and "running" not in key:
            assert torch.allclose(value, b[key], atol=1e-6), key
    with pytest.raises(TrainConfigError) as err:
        train(
            TrainConfig(arch="dope", steps=1, batch_size=2, init=str(weights)),
            SyntheticKosDataset(4, (32, 32), "dope"),
            tmp_path / "x",
            progress=False,
        )
    assert err.value.field == "init.arch"


def test_kp2_weights_warm_start_kp7(tmp_path):
    data = SyntheticKosDataset(4, (32, 32), "kosnet-kp2")
    first = train(
        TrainConfig(steps=2, batch_size=2, precision="fp32"), data, tmp_path / "kp2", progress=False
    )
    kp7 = train(
        TrainConfig(
            arch="kosnet-kp7",
            steps=1,
            batch_size=2,
            precision="fp32",
            lr=1e-12,
            init=str(tmp_path / "kp2" / "model.safetensors"),
        ),
        SyntheticKosDataset(4, (32, 32), "kosnet-kp7"),
        tmp_path / "kp7",
        progress=False,
    )
    a, b = first.model.state_dict(), kp7.model.state_dict()
    shared = [k for k in a if k in b and a[k].shape == b[k].shape and a[k].is_floating_point()]
    assert any(k.startswith("backbone.") for k in shared) and any(
        k.startswith("stages.azimuth.") for k in shared
    )
    for key in shared:
        if "running" not in key:
            assert torch.allclose(a[key], b[key], atol=1e-6), key
    # The keypoint stream's output layers differ in shape (2 vs 7 maps): fresh, not copied.
    fresh = [k for k in b if k not in a or a[k].shape != b[k].shape]
    assert fresh and all(k.startswith(("stages.keypoints.", "stages.links.")) for k in fresh)


def test_model_json_and_files(tmp_path):
    data = SyntheticKosDataset(4, (32, 24), "kosnet-kp2")
    train(
        TrainConfig(steps=2, batch_size=2, precision="bf16"),
        data,
        tmp_path,
        train_command="kosnet train x",
        progress=False,
    )
    assert {p.name for p in tmp_path.iterdir()} >= {
        "checkpoint.pt",
        "model.safetensors",
        "model.json",
        "log.jsonl",
    }
    assert not [p for p in tmp_path.iterdir() if p.name.endswith(".tmp")]
    meta = json.loads((tmp_path / "model.json").read_text())
    assert meta["input_size"] == [32, 24] and meta["train_command"] == "kosnet train x"
    assert meta["data_seeds"] == [0] and meta["objects"] == ["mug"]
    assert set(meta["metrics"]) >= {"steps", "final_loss", "final_losses"}


def test_batches_that_do_not_fit_are_named(tmp_path):
    data = SyntheticKosDataset(4, (32, 32), "kosnet-kp7")  # 7 keypoints
    with pytest.raises(DataError) as err:
        train(TrainConfig(steps=1, batch_size=2), data, tmp_path, progress=False)  # a KP2 network
    assert err.value.field == "batch.keypoints"
    with pytest.raises(DataError) as err:
        train(TrainConfig(steps=1, batch_size=8), data, tmp_path / "b", progress=False)
    assert err.value.field == "dataset"


@pytest.mark.parametrize(
    "kwargs, field",
    [
        (dict(steps=None), "steps"),
        (dict(steps=2, epochs=1.0), "steps"),
        (dict(steps=2, precision="fp16"), "precision"),
        (dict(steps=2, arch="dope2"), "arch"),
        (dict(steps=2, model_config="huge"), "model_config"),
        (dict(steps=2, batch_size=0), "batch_size"),
        (dict(steps=2, loss_weights={"azimuth": -1.0}), "loss_weights.azimuth"),
        (dict(steps=2, loss_weights={"yaw": 1.0}), "loss_weights.yaw"),
        (dict(steps=2, lr_decay=1.5), "lr_decay"),
    ],
)
def test_config_validation_names_the_field(kwargs, field):
    with pytest.raises(TrainConfigError) as err:
        TrainConfig(**kwargs)
    assert err.value.field == field and isinstance(err.value, ValueError)


@pytest.mark.skipif(torch.cuda.is_available(), reason="checks the message on machines without CUDA")
def test_cuda_without_cuda_is_a_clear_error(tmp_path):
    with pytest.raises(TrainConfigError) as err:
        train(TrainConfig(steps=1, batch_size=2, device="cuda"), SyntheticKosDataset(2, (16, 16)), tmp_path)
    assert err.value.field == "device"


def test_sampler_is_deterministic_sharded_and_resumable():
    data = list(range(10))
    ranks = [ResumableSampler(data, 2, r, seed=3) for r in range(2)]
    for s in ranks:
        s.set_epoch(1)
    shards = [[i for i, _, _ in s] for s in ranks]
    assert sorted(shards[0] + shards[1]) == list(range(10))
    again = ResumableSampler(data, 2, 0, seed=3)
    again.set_epoch(1)
    again.start = 2
    assert [i for i, _, _ in again] == shards[0][2:]
    other = ResumableSampler(data, 2, 0, seed=3)
    other.set_epoch(2)
    assert [i for i, e, _ in other] != shards[0] and {e for _, e, _ in other} == {2}
    assert sample_seed(3, 1, 4) == sample_seed(3, 1, 4) != sample_seed(3, 2, 4)


def test_seeded_samples_leave_global_rng_alone():
    data = SeededSamples(SyntheticKosDataset(2, (16, 16), augment=True))
    torch.manual_seed(5)
    expected = torch.rand(3)
    torch.manual_seed(5)
    a = data[(1, 0, 123)]["image"]
    assert torch.equal(torch.rand(3), expected)
    assert torch.equal(a, data[(1, 0, 123)]["image"]) and not torch.equal(a, data[(1, 0, 124)]["image"])


def test_datasets_with_set_epoch_see_the_sample_epoch():
    class EpochDataset(torch.utils.data.Dataset):
        epoch = -1

        def set_epoch(self, epoch):
            self.epoch = epoch

        def __len__(self):
            return 3

        def __getitem__(self, index):
            return self.epoch

    data = SeededSamples(EpochDataset())
    assert data[(0, 5, 1)] == 5 and data[(2, 7, 1)] == 7


def test_rerun_recording_holds_losses_samples_and_histograms(tmp_path):
    from tests.rrd import read_column, read_entities

    data = SyntheticKosDataset(4, (32, 32), "kosnet-kp2", objects=("mug", "plate"))
    config = TrainConfig(objects=("mug", "plate"), steps=4, batch_size=2, precision="fp32", angle_ce=0.5)
    rrd = tmp_path / "train.rrd"
    train(config, data, tmp_path / "run", progress=False, rerun=rrd, rerun_every=2)
    assert rrd.is_file() and not (tmp_path / "train.rrd.partial").exists()
    e = read_entities(rrd)
    for series in ("train/loss", "train/loss/keypoints", "train/loss/azimuth_ce", "train/lr"):
        assert len(read_column(rrd, f"/{series}", "Scalars:scalars")) == 4, series
    losses = [v[0] for v in read_column(rrd, "/train/loss", "Scalars:scalars")]
    logged = [r["loss"] for r in _log(tmp_path / "run")]
    assert losses == pytest.approx(logged, rel=1e-6)
    for obj in ("mug", "plate"):
        for source in ("target", "pred"):
            for key in ("center", "north", "circle"):
                assert "Image:buffer" in e[f"/sample/{obj}/{source}/{key}"], (obj, source, key)
        assert "BarChart:values" in e[f"/charts/{obj}/azimuth_pred"]
        target = read_column(rrd, f"/charts/{obj}/azimuth_target", "BarChart:values")
        assert len(target) == 2  # steps 2 and 4
        assert max(target[0][0]["buffer"]) == pytest.approx(1.0, abs=0.1)  # read at the centre peak
    assert "Image:buffer" in e["/sample/image"]


def test_rerun_every_must_be_positive(tmp_path):
    from kosnet.errors import KosnetError

    data = SyntheticKosDataset(2, (32, 32), "dope")
    config = TrainConfig(arch="dope", steps=1, batch_size=2, precision="fp32")
    with pytest.raises(KosnetError, match="rerun_every"):
        train(config, data, tmp_path, progress=False, rerun=tmp_path / "x.rrd", rerun_every=0)


def test_rerun_recording_of_a_dope_run_holds_its_maps(tmp_path):
    from tests.rrd import read_entities

    data = SyntheticKosDataset(2, (32, 32), "dope")
    rrd = tmp_path / "dope.rrd"
    train(
        TrainConfig(arch="dope", steps=2, batch_size=2, precision="fp32"),
        data,
        tmp_path / "r",
        progress=False,
        rerun=rrd,
        rerun_every=1,
    )
    e = read_entities(rrd)
    for source in ("target", "pred"):
        for key in ("centroid", "corners"):
            assert "Image:buffer" in e[f"/sample/mug/{source}/{key}"]
    assert not any(k.startswith("/charts/") for k in e)  # DOPE has no histograms
    assert "/train/loss/beliefs" in e


def test_auto_precision_is_resolved_and_recorded(tmp_path, monkeypatch):
    from kosnet.model import precision as precision_mod

    assert TrainConfig(steps=1).precision == "auto"  # the default
    data = SyntheticKosDataset(4, (32, 32), "kosnet-kp2")
    train(TrainConfig(steps=2, batch_size=2, checkpoint_every=1), data, tmp_path, progress=False)
    meta = json.loads((tmp_path / "model.json").read_text())
    expected = "bf16" if precision_mod.native_bf16("cpu") else "fp32"
    assert meta["train_config"]["precision"] == expected
    assert load_checkpoint(tmp_path / "checkpoint.pt")["config"]["precision"] == expected
    # Resumed with auto, the run keeps its checkpoint's precision whatever this machine would pick.
    monkeypatch.setattr(precision_mod, "native_bf16", lambda device: expected == "fp32")
    train(TrainConfig(steps=3, batch_size=2), data, tmp_path, progress=False)
    meta = json.loads((tmp_path / "model.json").read_text())
    assert meta["train_config"]["precision"] == expected and meta["metrics"]["steps"] == 3
    # An explicit other precision is refused on resume, naming the field.
    other = "fp32" if expected == "bf16" else "bf16"
    with pytest.raises(TrainConfigError) as err:
        train(TrainConfig(steps=4, batch_size=2, precision=other), data, tmp_path, progress=False)
    assert err.value.field == "precision"
