"""Where the detector's training time goes at the demo's size, and crops per CPU-second per setting.

Builds what ``mbw fit --config conf/demo.yaml`` trains in iteration 1: the demo scene
(:class:`~mbw.datamodules.SyntheticDataModule`, 2 views x 300 frames, 320x240), the real
:class:`~mbw.datamodules.crops.KeypointCropDataset` behind its loaders, a
:class:`~mbw.models.detector.KeypointDetector` (``hrnet_tiny_w16``, 128 px crops, 32 px heatmaps,
batch 16, lr 5e-3) and a Lightning Trainer with a TensorBoard logger, a per-epoch checkpoint and a
validation pass per epoch, as ``mbw fit`` has them. The labeled set is the manual labels plus the
true keypoints on every ``--every``-th frame (a labeled set the size of iteration 1's; for
throughput the labels' quality does not matter).

Each setting (one quoted ``key=value,...`` string, keys in :class:`Setting`) trains ``epochs`` x
``samples`` crops. CPU time is user+sys of this process and of its DataLoader workers
(``resource.getrusage``), so it does not count other users of a shared machine. With
``workers=0`` a per-stage table splits the CPU time: decode (frame read), crop (warp),
heatmap targets, collate+rest of loading, augment (photometric), forward (the network),
backward, optimizer, logging, validation, and the rest (Lightning, the loss, checkpoints, loader set-up).
``--repeats`` runs every setting again, interleaved (A B C A B C), so settings compare under the
same load.

    python -m benchmarks.detector_throughput --settings "" "channels_last=false" "compile=true" \\
        --json /tmp/throughput.json

(Run it as a module from the repository root, so the working tree's ``mbw`` is imported, not an
installed one.) Prints markdown tables; ``--json PATH`` writes their rows and every run's raw timings (rewritten
after each run, so an interrupted benchmark keeps the runs it finished).
"""

from __future__ import annotations

import argparse
import logging
import resource
import tempfile
import time
import warnings
from collections import defaultdict
from contextlib import contextmanager
from dataclasses import asdict, dataclass

import lightning as L
import numpy as np
import torch

from benchmarks.detector_training import parse_setting
from benchmarks.table import Report, add_json_argument

STAGES = ("decode", "crop", "heatmap targets", "collate+loader", "augment", "forward", "backward", "optimizer",
          "logging", "validation", "other")


@dataclass(frozen=True)
class Setting:
    """One training run; the defaults are the demo's detector (conf/demo.yaml) and the package's
    current defaults."""

    backbone: str = "hrnet_tiny_w16"
    head_channels: int = 0  # the head's hidden width (0: the detector's default, half the backbone's channels)
    input_size: int = 128
    heatmap_size: int = 32
    batch_size: int = 16
    epochs: int = 2
    samples: int = 960
    threads: int = 1
    workers: int = 0
    channels_last: bool = True
    compile: bool = False
    photometric: str = "batch"  # batch (the detector's) | sample (one image at a time) | off
    cache_frames: bool = True  # the DataModule's frame cache (frame_cache_mb 512; false: 0)
    val_every: int = 1  # validation every N epochs
    val_batches: float = 1.0  # fraction (or number, when > 1) of validation batches

    @classmethod
    def parse(cls, text: str) -> Setting:
        return parse_setting(cls(), text)

    def name(self) -> str:
        base = asdict(Setting())
        return ", ".join(f"{k}={v}" for k, v in asdict(self).items() if v != base[k]) or "baseline (demo)"


def cpu_seconds() -> float:
    """user+sys of this process and of its finished children (DataLoader workers)."""
    own, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime


class StageClock:
    """Process CPU seconds per stage; stages nest by subtraction (an inner stage's time is taken out
    of the stage around it), so the stages add up to the total."""

    def __init__(self) -> None:
        self.seconds: dict[str, float] = defaultdict(float)
        self.enabled = True
        self._stack: list[list] = []  # [name, start, inner seconds]

    def start(self, name: str) -> None:
        if self.enabled:
            if any(entry[0] == "validation" for entry in self._stack):
                name = "validation"  # validation's own forward, decode, ... count as validation
            self._stack.append([name, time.process_time(), 0.0])

    def stop(self) -> None:
        if not self.enabled or not self._stack:
            return
        name, t0, inner = self._stack.pop()
        dt = time.process_time() - t0
        self.seconds[name] += dt - inner
        if self._stack:
            self._stack[-1][2] += dt

    @contextmanager
    def stage(self, name: str):
        self.start(name)
        try:
            yield
        finally:
            self.stop()


def _timed(clock: StageClock, name: str, fn):
    def wrapper(*args, **kwargs):
        with clock.stage(name):
            return fn(*args, **kwargs)
    return wrapper


class StageCallback(L.Callback):
    """Lightning hooks -> stages: a batch's loading (between batches), backward, optimizer step,
    validation (everything in it, its loading too)."""

    def __init__(self, clock: StageClock) -> None:
        self.clock = clock

    def on_train_epoch_start(self, trainer, pl_module) -> None:
        self.clock.start("collate+loader")

    def on_train_batch_start(self, trainer, pl_module, batch, batch_idx) -> None:
        self.clock.stop()

    def on_before_backward(self, trainer, pl_module, loss) -> None:
        self.clock.start("backward")

    def on_after_backward(self, trainer, pl_module) -> None:
        self.clock.stop()

    def on_before_optimizer_step(self, trainer, pl_module, optimizer) -> None:
        self.clock.start("optimizer")

    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx) -> None:
        self.clock.stop()
        self.clock.start("collate+loader")  # until the next batch arrives

    def on_train_epoch_end(self, trainer, pl_module) -> None:
        self.clock.stop()  # the loader's last (empty) fetch

    def on_validation_start(self, trainer, pl_module) -> None:
        self.clock.stop()  # validation runs between the last batch and the epoch's end
        self.clock.start("validation")

    def on_validation_end(self, trainer, pl_module) -> None:
        self.clock.stop()
        self.clock.start("collate+loader")


class PerSamplePhotometric(torch.nn.Module):
    """The detector's photometric augmentation applied one image at a time (the per-sample variant)."""

    def __init__(self, aug: torch.nn.Module) -> None:
        super().__init__()
        self.aug = aug

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        return torch.cat([self.aug(im[None]) for im in images])


def codec(s: Setting):
    """The detector's codec of a setting (the demo's sigma)."""
    from mbw.codecs.heatmaps import HeatmapCodec

    return HeatmapCodec(s.input_size, s.heatmap_size, 1.5)


def demo_datamodule(s: Setting, every: int, cache: str | None):
    """The demo scene's DataModule with a labeled set: manual labels + true keypoints every ``every`` frames."""
    from mbw.boxes import sequence_boxes
    from mbw.datamodules import SyntheticDataModule
    from mbw.labels import LabelSet

    dm = SyntheticDataModule(cache_dir=cache, codec=codec(s),
                             batch_size=s.batch_size, samples_per_epoch=s.samples, num_workers=s.workers,
                             frame_cache_mb=512 if s.cache_frames else 0)
    dm.setup("fit")
    assert dm.ground_truth is not None and dm.manual is not None and dm.sequence is not None
    W_gt = np.asarray(dm.ground_truth.W, np.float32)
    accepted = dm.manual.copy()
    accepted[::every] = True
    labels = LabelSet(W=np.where(accepted[..., None, None], W_gt, np.nan).astype(np.float32), manual=dm.manual,
                      accepted=accepted)
    seq = dm.sequence
    labels.box = sequence_boxes(W_gt, [seq.image_size(v) for v in range(seq.num_views)], pad=0.1, window=5)
    dm.set_labels(labels)
    return dm


def run_setting(s: Setting, every: int, cache: str | None, clock_stages: bool) -> dict:
    from lightning.pytorch.callbacks import ModelCheckpoint
    from lightning.pytorch.loggers import TensorBoardLogger

    import mbw.codecs.heatmaps as heatmaps_mod
    import mbw.datamodules.crops as crops_mod
    from mbw.models.detector import KeypointDetector

    torch.set_num_threads(s.threads)
    torch.manual_seed(0)
    dm = demo_datamodule(s, every, cache)
    model = KeypointDetector.from_skeleton(dm.skeleton, backbone=s.backbone, codec=dm.codec, lr=5e-3, flip_test=True,
                                           photometric=s.photometric != "off", schedule_epochs=s.epochs,
                                           head_channels=s.head_channels or None)
    if not s.channels_last:  # weights and the network's input in the default (NCHW) layout
        model.to(memory_format=torch.contiguous_format)
        model.backbone.register_forward_pre_hook(lambda m, args: (args[0].contiguous(),))
    if s.photometric == "sample":
        model.photometric = PerSamplePhotometric(model.photometric)
    compiled = ""
    if s.compile:
        model.backbone.compile()
        model.head.compile()
        compiled = "compiled (inductor)"
    clock = StageClock()
    clock.enabled = clock_stages and s.workers == 0
    saved = {}
    if clock.enabled:  # wrap the dataset's stages and the model's parts
        seq = dm.sequence
        seq.frame = _timed(clock, "decode", seq.frame)
        for module, name, stage in ((crops_mod, "warp_crop", "crop"),
                                    (heatmaps_mod, "gaussian_heatmaps", "heatmap targets")):  # in HeatmapCodec.encode
            saved[module, name] = getattr(module, name)
            setattr(module, name, _timed(clock, stage, saved[module, name]))
        if model.photometric is not None:
            model.photometric.register_forward_pre_hook(lambda *a: clock.start("augment"))
            model.photometric.register_forward_hook(lambda *a: clock.stop())
        model.log = _timed(clock, "logging", model.log)
        model.register_forward_pre_hook(lambda *a: clock.start("forward"))
        model.register_forward_hook(lambda *a: clock.stop())
    out = tempfile.mkdtemp(prefix="mbw-throughput-")
    trainer = L.Trainer(
        max_epochs=s.epochs, accelerator="cpu", devices=1, logger=TensorBoardLogger(out), log_every_n_steps=10,
        num_sanity_val_steps=0, reload_dataloaders_every_n_epochs=1, enable_progress_bar=False,
        enable_model_summary=False, check_val_every_n_epoch=s.val_every, limit_val_batches=s.val_batches,
        callbacks=[ModelCheckpoint(dirpath=out, save_last=True, every_n_epochs=1), *([StageCallback(clock)]
                                                                                     if clock.enabled else [])],
    )
    c0, w0 = cpu_seconds(), time.perf_counter()
    with clock.stage("other"):  # what no inner stage claims: Lightning, loss, checkpoints, loader set-up
        trainer.fit(model, datamodule=dm)
    cpu, wall = cpu_seconds() - c0, time.perf_counter() - w0
    for (module, name), fn in saved.items():
        setattr(module, name, fn)
    crops = s.epochs * s.samples
    stages = dict(clock.seconds)
    if clock.enabled:
        stages = {k: stages.get(k, 0.0) for k in STAGES}
    return {"setting": s.name(), "crops": crops, "cpu_s": cpu, "wall_s": wall, "crops_per_cpu_s": crops / cpu,
            "compiled": compiled, "stages": stages if clock.enabled else {}}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--settings", nargs="+", default=[""], help="comma-separated key=value overrides per run")
    p.add_argument("--repeats", type=int, default=1, help="run all settings this many times, interleaved")
    p.add_argument("--every", type=int, default=4, help="true keypoints on every N-th frame join the labeled set")
    p.add_argument("--cache", default=None, help="scene cache (default $MBW_CACHE)")
    p.add_argument("--no-stages", action="store_true", help="no per-stage clocks (pure throughput)")
    add_json_argument(p)
    args = p.parse_args()
    report = Report("detector_throughput", args)
    warnings.filterwarnings("ignore")
    logging.getLogger("lightning.pytorch").setLevel(logging.ERROR)
    settings = [Setting.parse(t) for t in args.settings]
    results: list[dict] = []
    report.data = {"settings": [asdict(s) for s in settings], "runs": results}
    for rep in range(args.repeats):
        for s in settings:
            r = run_setting(s, args.every, args.cache, not args.no_stages)
            r["repeat"] = rep
            results.append(r)
            report.write(args.json)  # the runs so far (an interrupted benchmark keeps them)
            print(f"{r['setting']} (run {rep + 1}): {r['crops_per_cpu_s']:.1f} crops/CPU-s, {r['cpu_s']:.1f} CPU-s, "
                  f"{r['wall_s']:.1f} s wall{', ' + r['compiled'] if r['compiled'] else ''}", flush=True)
    base = [r["crops_per_cpu_s"] for r in results if r["setting"] == settings[0].name()]
    ref = float(np.mean(base))
    speed = report.table(["setting", "crops/CPU-s (each run)", "mean", "vs first", "CPU-s per run"],
                         formats={"crops/CPU-s (each run)": lambda v: ", ".join(f"{x:.1f}" for x in v), "mean": ".1f",
                                  "vs first": lambda v: f"{v:.2f}x", "CPU-s per run": ".1f"})
    for s in settings:
        rs = [r for r in results if r["setting"] == s.name()]
        v = [r["crops_per_cpu_s"] for r in rs]
        speed.add(s.name(), v, np.mean(v), np.mean(v) / ref, np.mean([r["cpu_s"] for r in rs]))
    print("\n" + speed.markdown())
    staged = [r for r in results if r["stages"]]
    if staged:
        names = list(dict.fromkeys(r["setting"] for r in staged))
        share = dict.fromkeys(names, lambda v: f"{v[0]:.1f} s ({v[1]:.0f}%)")
        per_stage = report.table(["stage", *names], formats=share,
                                 title="CPU seconds per stage (mean over repeats; share of the run's CPU time):")
        for st in STAGES:
            cells = []
            for n in names:
                rs = [r for r in staged if r["setting"] == n]
                sec = np.mean([r["stages"][st] for r in rs])
                cells.append([sec, 100 * sec / np.mean([r["cpu_s"] for r in rs])])
            per_stage.add(st, *cells)
        print("\n" + per_stage.markdown())
    report.write(args.json)
    if args.json is not None:
        print(f"\nJSON: {args.json}")


if __name__ == "__main__":
    main()
