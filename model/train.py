"""Training MarsNet on the factory's shards: the paper's recipe, a variance head, checkpoints and a run directory.

The recipe (Teil, Bateman and Schaub; REFERENCE section 1) is the default: Adam, the learning rate divided by 10
after 5 epochs without improvement of the validation loss, Huber loss on the mean, batch 14, 40 epochs, a 90 / 10
split. The split is by episode (:func:`marsopnav.model.data.episode_split`): frames of one orbit arc are nearly
alike, so a split by frame would let the validation set leak into training.

Loss per sample, summed over the three outputs (x, y, r in px):

    Huber_delta(mu - y)  +  0.5 (ln sigma^2 + (y - stopgrad(mu))^2 / sigma^2)

The second term is the Gaussian negative log-likelihood with the mean detached ("detached-mean" NLL, as opposed to
beta-NLL, Seitzer et al. 2022, ICLR, "On the Pitfalls of Heteroscedastic Uncertainty Estimation with Probabilistic
Neural Networks"). Detaching means the mean is trained by the paper's Huber loss alone, exactly as without the
variance head, so the mean's accuracy cannot suffer from it (a plain NLL lets the net buy a lower loss by inflating
sigma on hard images and neglecting their mean; beta-NLL softens that but still couples the two), while the variance
head learns the residuals' size. Since training residuals understate the error on unseen images, the sigmas are
then rescaled on the validation split (:mod:`marsopnav.model.calibration`) and the scale is part of the exported
model.

Augmentation draws, per image and epoch, one of the shape-keeping dihedral transforms (mirror, quarter turns for a
square frame) and moves the labels with it (:func:`marsopnav.model.data.dihedral_labels`). It is applied to the
prepared (normalised, pooled) image: with H and W multiples of the pooling factor, mirroring or turning commutes
with the pooling exactly.

Determinism: every epoch seeds its shuffle and transforms from ``(seed, epoch)`` and torch's generator (dropout)
from the same pair, and a checkpoint holds model, optimizer and scheduler state, so ``--resume`` from the end of
epoch k continues exactly as the uninterrupted run (on CPU with the same thread count).
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch
from torch import nn

from marsopnav import __version__, git_commit
from marsopnav.renderer.imageio import atomic_path, write_json

from .config import PRESETS, MarsNetConfig, model_config, multiply_adds
from .data import LABELS, SampleSet, dihedral_count, dihedral_labels, dihedral_params, episode_split, load_samples
from .errors import ModelConfigError, TrainingDataError
from .network import MarsNet, count_parameters, prunable, prune_state_dict, read_checkpoint

CHECKPOINT = "checkpoints/last.pt"
#: Training frames (evenly spread) on which the limb refinement's bias correction is fitted.
BIAS_FRAMES = 2000
#: Training frames (evenly spread) on which the int8 model's activation ranges are calibrated.
INT8_CALIBRATION_FRAMES = 64
BEST = "checkpoints/best.pt"


def bias_frames(train_idx: np.ndarray, count: int = BIAS_FRAMES) -> np.ndarray:
    """``count`` indices evenly spaced over the whole list ``train_idx`` (all of it when shorter): the frames of the
    limb refinement's bias correction, the int8 calibration and the parity check, spread over all episodes."""
    train_idx = np.asarray(train_idx)
    if len(train_idx) <= count:
        return train_idx
    return train_idx[np.unique(np.round(np.linspace(0, len(train_idx) - 1, count)).astype(np.int64))]


@dataclass(frozen=True)
class TrainOptions:
    """Options of one training run (the ``marsopnav train`` flags); :meth:`validate` names the first bad one."""

    data_dirs: tuple[str, ...]
    out_dir: str
    model: str = "marsnet-lite"
    epochs: int = 40
    batch: int = 14
    lr: float = 1e-3
    val_fraction: float = 0.1
    seed: int = 0
    device: str = "auto"
    #: CPU threads for torch (None: torch's default).
    workers: int | None = None
    resume: bool = False
    #: Train on a dataset whose render job is unfinished (the shards its manifest lists); recorded in the card.
    allow_incomplete: bool = False
    augment: bool = True
    huber_delta_px: float = 1.0
    lr_patience: int = 5
    lr_factor: float = 0.1
    #: Write model.onnx (and the int8 model) at the end; off only for tests of the training loop itself.
    export: bool = True
    quantize: bool = True
    parity_images: int = 32
    progress: bool = True
    #: Replace preset arguments of the model (``widths``, ``downsample``, ...).
    model_overrides: dict = field(default_factory=dict)
    #: A checkpoint (``model.pt`` or ``checkpoints/*.pt``) whose weights the run starts from; with ``epochs = 0``
    #: nothing trains and the run only calibrates and exports those weights (e.g. to add the limb refinement to a
    #: trained backbone).
    init: str | None = None

    def validate(self) -> TrainOptions:
        if not self.data_dirs:
            raise ModelConfigError("train: give at least one DATA_DIR")
        checks = [
            ("--epochs", self.epochs >= (0 if self.init else 1), "an integer >= 1 (>= 0 with --init)"),
            ("--batch", self.batch >= 2, "an integer >= 2"),
            ("--lr", self.lr > 0 and math.isfinite(self.lr), "a positive number"),
            ("--val-fraction", 0 < self.val_fraction < 1, "a fraction in (0, 1)"),
            ("--device", self.device in ("auto", "cpu", "cuda"), "auto, cpu or cuda"),
            ("--workers", self.workers is None or self.workers >= 1, "an integer >= 1"),
            ("--model", self.model in PRESETS, f"one of {', '.join(sorted(PRESETS))}"),
        ]
        for flag, ok, expected in checks:
            if not ok:
                value = {
                    "--epochs": self.epochs,
                    "--batch": self.batch,
                    "--lr": self.lr,
                    "--device": self.device,
                    "--val-fraction": self.val_fraction,
                    "--workers": self.workers,
                    "--model": self.model,
                }[flag]
                raise ModelConfigError(f"train {flag} {value!r}: expected {expected}")
        return self


@dataclass
class TrainResult:
    out_dir: Path
    card: dict
    metrics: list[dict]
    interrupted: bool = False


def select_device(name: str) -> torch.device:
    if name == "cuda" and not torch.cuda.is_available():
        raise ModelConfigError("train --device cuda: no CUDA device is available to torch here")
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    return torch.device(name)


def loss_terms(mean_px: torch.Tensor, log_var_px2: torch.Tensor, target_px: torch.Tensor, delta_px: float):
    """(Huber on the mean, detached-mean Gaussian NLL), each averaged over the batch and summed over the outputs."""
    huber = nn.functional.huber_loss(mean_px, target_px, delta=delta_px, reduction="none").sum(1).mean()
    lv = log_var_px2.clamp(-20.0, 20.0)
    resid2 = (target_px - mean_px.detach()) ** 2
    nll = (0.5 * (lv + resid2 * torch.exp(-lv))).sum(1).mean()
    return huber, nll


def prepare_images(model: MarsNet, images, batch: int = 64) -> torch.Tensor:
    """Stack raw ``(H, W)`` images through the model's fixed input stage: ``(N, 1, H / d, W / d)`` float32, CPU."""
    out = []
    with torch.no_grad():
        for k in range(0, len(images), batch):
            x = torch.from_numpy(np.stack([np.asarray(im, dtype=np.float32) for im in images[k : k + batch]]))[:, None]
            out.append(model.prepare(x.to(model.black_offset_dn.device)).cpu())
    return torch.cat(out)


def _augment(x: torch.Tensor, y: np.ndarray, codes: np.ndarray, shape_px) -> tuple[torch.Tensor, np.ndarray]:
    """Apply dihedral transform ``codes[i]`` to prepared image ``x[i]`` and its labels ``y[i]`` (x, y, r px)."""
    x = x.clone()
    y = y.copy()
    for code in np.unique(codes):
        if code == 0:
            continue
        sel = np.flatnonzero(codes == code)
        mirror, turns = dihedral_params(int(code), shape_px)
        xs = x[sel].flip(-1) if mirror else x[sel]
        x[sel] = xs.rot90(turns, dims=(-2, -1)) if turns else xs
        y[sel, :2] = dihedral_labels(y[sel, :2], mirror, turns, shape_px)
    return x, y


def predict_prepared(model: MarsNet, prepared: torch.Tensor, device, batch: int = 128) -> tuple[np.ndarray, np.ndarray]:
    """(mean ``(N, 3)`` px, log-variance ``(N, 3)`` px^2) of prepared images, in eval mode."""
    model.eval()
    means, lvs = [], []
    with torch.no_grad():
        for k in range(0, len(prepared), batch):
            m, lv = model.forward_prepared(prepared[k : k + batch].to(device))
            means.append(m.double().cpu().numpy())
            lvs.append(lv.double().cpu().numpy())
    return np.concatenate(means), np.concatenate(lvs)


def rmse_px(err: np.ndarray) -> list[float]:
    return np.sqrt(np.mean(np.asarray(err) ** 2, axis=0)).tolist()


def _save(path: Path, state: dict) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path, durable=True) as tmp:
        torch.save(state, tmp)


def load_checkpoint(path: Path) -> dict:
    """A checkpoint's dict (:func:`marsopnav.model.network.read_checkpoint`: exit 2 naming the file when it is
    missing or not a checkpoint)."""
    return read_checkpoint(path)


def _run_identity(opts: TrainOptions, cfg: MarsNetConfig, samples: SampleSet) -> dict:
    """What a resumed run must share with the checkpoint's run."""
    return {
        "architecture": cfg.architecture(),
        "input_shape_px": list(cfg.input_shape_px),
        "estimate_black": cfg.estimate_black,
        "manifests_sha256": samples.manifests_sha256,
        "seed": opts.seed,
        "batch": opts.batch,
        "val_fraction": opts.val_fraction,
        "augment": opts.augment,
        "huber_delta_px": opts.huber_delta_px,
    }


class _Progress:
    """A rich progress bar per epoch (images/s), or nothing."""

    def __init__(self, enabled: bool, console):
        self.enabled, self.console = enabled, console

    def __enter__(self):
        if self.enabled:
            from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

            self.bar = Progress(
                TextColumn("{task.description}"),
                BarColumn(),
                MofNCompleteColumn(),
                TextColumn("{task.fields[rate]:.0f} img/s  loss {task.fields[loss]:.3f}"),
                TimeElapsedColumn(),
                console=self.console,
                transient=False,
            )
            self.bar.__enter__()
        return self

    def __exit__(self, *exc):
        if self.enabled:
            self.bar.__exit__(*exc)

    def start(self, description: str, total: int):
        if self.enabled:
            self.task = self.bar.add_task(description, total=total, rate=0.0, loss=float("nan"))

    def advance(self, n: int, rate: float, loss: float):
        if self.enabled:
            self.bar.update(self.task, advance=n, rate=rate, loss=loss)


def train(opts: TrainOptions, console=None) -> TrainResult:
    """Train, calibrate and export one run into ``opts.out_dir`` (see the module docstring and the README)."""
    from rich.console import Console

    opts.validate()
    console = console or Console(stderr=True)
    say = console.print
    out = Path(opts.out_dir)
    if out.exists() and not out.is_dir():
        raise ModelConfigError(f"train --out {out}: exists and is not a directory")
    last_path, best_path = out / CHECKPOINT, out / BEST
    if opts.resume and not last_path.exists():
        raise ModelConfigError(f"train --resume: {out} holds no checkpoint ({CHECKPOINT})")
    if not opts.resume and last_path.exists():
        raise ModelConfigError(
            f"train --out {out}: already holds a run; add --resume to continue it or choose another directory"
        )
    device = select_device(opts.device)
    if opts.workers is not None:
        torch.set_num_threads(opts.workers)

    t_load = time.perf_counter()
    samples = load_samples(opts.data_dirs, allow_missing=opts.allow_incomplete)
    for d, n_skip in zip(samples.directories, samples.skipped):
        say(f"{d}: skipped {n_skip} invalid sample(s)")
    say(
        f"{len(samples)} valid samples of {samples.input_shape_px[1]} x {samples.input_shape_px[0]} px, "
        f"{samples.sensor_mode} sensor (black {samples.black_offset_dn:g} DN, scale {samples.scale_dn:g} DN), "
        f"read in {time.perf_counter() - t_load:.1f} s"
    )
    for note in samples.notes:
        say(f"note: {note}")
    cfg = model_config(
        opts.model,
        samples.input_shape_px,
        samples.black_offset_dn,
        samples.scale_dn,
        intrinsics_px=samples.intrinsics_px,
        **{"sensor_mode": samples.sensor_mode, "bit_depth": samples.bit_depth, **opts.model_overrides},
    )
    identity = _run_identity(opts, cfg, samples)
    state = None
    if opts.resume:
        state = load_checkpoint(last_path)
        theirs = state.get("identity", {})
        diff = [k for k in identity if theirs.get(k) != identity[k]]
        if diff:
            raise ModelConfigError(
                f"train --resume: {out} is a run of another configuration (differs in "
                f"{', '.join(diff)}); start a new --out instead"
            )
    train_idx, val_idx, val_episodes = episode_split(
        samples.meta["dataset"], samples.meta["episode"], opts.val_fraction, opts.seed
    )
    if len(train_idx) < 2:
        raise TrainingDataError(f"only {len(train_idx)} training sample(s) after the split; render more episodes")
    say(
        f"split by episode (seed {opts.seed}): {len(train_idx)} train, {len(val_idx)} validation samples "
        f"({len(val_episodes)} episode(s))"
    )

    torch.manual_seed(opts.seed)
    model = MarsNet(cfg)
    init_run = None
    if opts.init:
        init = load_checkpoint(Path(opts.init))
        init_cfg = MarsNetConfig.from_json(init["config"])
        theirs = init_cfg.architecture()
        weights, pruned_from = init["model"], None
        if theirs != cfg.architecture():
            if not prunable(init_cfg, cfg):
                diff = [k for k in theirs if theirs[k] != cfg.architecture().get(k)]
                raise ModelConfigError(f"train --init {opts.init}: a model of another architecture ({', '.join(diff)})")
            weights, pruned_from = prune_state_dict(weights, init_cfg, cfg), list(init_cfg.stage_blocks)
            say(f"pruned {opts.init}'s ResNet blocks per stage {pruned_from} -> {list(cfg.stage_blocks)}")
        model.load_state_dict(weights)
        with torch.no_grad():  # the input normalisation is these shards', not the init run's (persistent buffers)
            model.black_offset_dn.fill_(float(cfg.black_offset_dn))
            model.inv_scale.fill_(1.0 / float(cfg.scale_dn))
        model.set_calibration(cfg.calibration_log_var)  # the raw head: calibration is fitted again below
        say(f"weights from {opts.init}")
        init_run = _init_history(init)
        init_black = MarsNetConfig.from_json(init["config"]).estimate_black
        if init_black != cfg.estimate_black:
            say(
                f"note: {opts.init} was trained with estimate_black = {init_black}, this run uses "
                f"{cfg.estimate_black} (another input normalisation; recorded in the card)"
            )
        init_run = dict(init_run or {}, estimate_black=init_black)
        if pruned_from is not None:
            init_run["pruned_from_blocks_per_stage"] = pruned_from
    prepared = prepare_images(model, samples.images)
    bias_idx = bias_frames(train_idx)
    # The parity and int8 calibration frames are spread over all episodes (the first ones come from 2-4 episodes);
    # the int8 model is graded on every validation frame.
    parity_idx = bias_frames(val_idx, opts.parity_images)
    keep_raw = {
        "val": [samples.images[i] for i in parity_idx],
        "train": [samples.images[i] for i in bias_frames(train_idx, INT8_CALIBRATION_FRAMES)],
        "val_all": [samples.images[i] for i in val_idx] if model.refiner is not None or opts.quantize else [],
        "bias": [samples.images[i] for i in bias_idx] if model.refiner is not None else [],
    }
    samples.images = []  # the prepared copy is what training reads; free the raw frames
    model = model.to(device)
    labels = samples.labels
    optimizer = torch.optim.Adam(model.parameters(), lr=opts.lr)
    scheduler = torch.optim.lr_scheduler.ReduceLROnPlateau(
        optimizer, mode="min", factor=opts.lr_factor, patience=opts.lr_patience
    )
    metrics: list[dict] = []
    best = {"epoch": None, "val_rmse_px": math.inf}
    start_epoch = 0
    if state is not None:
        model.load_state_dict(state["model"])
        optimizer.load_state_dict(state["optimizer"])
        scheduler.load_state_dict(state["scheduler"])
        metrics, best, start_epoch = state["metrics"], state["best"], state["epoch"]
        say(f"resuming {out} after epoch {start_epoch}")
    n_codes = dihedral_count(cfg.input_shape_px) if opts.augment else 1
    split = {
        "seed": opts.seed,
        "val_fraction": opts.val_fraction,
        "train_samples": int(len(train_idx)),
        "val_samples": int(len(val_idx)),
        "val_episodes": [list(k) for k in val_episodes],
    }

    interrupted = False
    with _Progress(opts.progress, console) as bar:
        try:
            for epoch in range(start_epoch, opts.epochs):
                t0 = time.perf_counter()
                torch.manual_seed(int(np.random.SeedSequence([opts.seed, epoch]).generate_state(1)[0]))
                rng = np.random.default_rng(np.random.SeedSequence([opts.seed, epoch]))
                order = rng.permutation(train_idx)
                codes = rng.integers(0, n_codes, size=len(order))
                model.train()
                bar.start(f"epoch {epoch + 1}/{opts.epochs}", len(order))
                sums, n_seen = np.zeros(2), 0
                for k in range(0, len(order), opts.batch):
                    idx = order[k : k + opts.batch]
                    if len(idx) < 2:  # BatchNorm needs two samples
                        continue
                    x, y = _augment(prepared[idx], labels[idx], codes[k : k + opts.batch], cfg.input_shape_px)
                    mean, lv = model.forward_prepared(x.to(device))
                    huber, nll = loss_terms(mean, lv, torch.from_numpy(y).float().to(device), opts.huber_delta_px)
                    optimizer.zero_grad(set_to_none=True)
                    (huber + nll).backward()
                    optimizer.step()
                    sums += [huber.item() * len(idx), nll.item() * len(idx)]
                    n_seen += len(idx)
                    bar.advance(len(idx), n_seen / (time.perf_counter() - t0), sums.sum() / n_seen)
                mean, lv = predict_prepared(model, prepared[val_idx], device)
                with torch.no_grad():
                    vh, vn = loss_terms(
                        torch.from_numpy(mean),
                        torch.from_numpy(lv),
                        torch.from_numpy(labels[val_idx]),
                        opts.huber_delta_px,
                    )
                val_loss = float(vh + vn)
                scheduler.step(val_loss)
                rmse = rmse_px(mean - labels[val_idx])
                seconds = time.perf_counter() - t0
                row = {
                    "epoch": epoch + 1,
                    "train_loss": float(sums.sum() / n_seen),
                    "train_huber": float(sums[0] / n_seen),
                    "train_nll": float(sums[1] / n_seen),
                    "val_loss": val_loss,
                    "val_huber": float(vh),
                    "val_nll": float(vn),
                    **{f"val_rmse_{k}": v for k, v in zip(LABELS, rmse)},
                    "lr": float(optimizer.param_groups[0]["lr"]),
                    "seconds": seconds,
                    "images_per_s": n_seen / seconds,
                }
                metrics.append(row)
                total_rmse = float(np.sqrt(np.mean(np.square(rmse))))
                is_best = total_rmse < best["val_rmse_px"]
                if is_best:
                    best = {"epoch": epoch + 1, "val_rmse_px": total_rmse}
                ckpt = {
                    "config": cfg.to_json(),
                    "model": model.state_dict(),
                    "optimizer": optimizer.state_dict(),
                    "scheduler": scheduler.state_dict(),
                    "epoch": epoch + 1,
                    "metrics": metrics,
                    "best": best,
                    "identity": identity,
                    "split": split,
                    "options": _options_json(opts),
                }
                if is_best:
                    _save(best_path, ckpt)
                _save(last_path, ckpt)
                _write_metrics(out, metrics)
                say(
                    f"epoch {epoch + 1}: train {row['train_loss']:.3f}, val {val_loss:.3f}, val RMSE x {rmse[0]:.2f} "
                    f"y {rmse[1]:.2f} r {rmse[2]:.2f} px, lr {row['lr']:.1e}, {seconds:.1f} s "
                    f"({row['images_per_s']:.0f} img/s)"
                )
        except KeyboardInterrupt:
            interrupted = True
    if interrupted:
        if metrics:
            say(
                f"interrupted: the last checkpoint ({last_path}) holds epoch {metrics[-1]['epoch']}; continue with "
                "--resume"
            )
        else:
            say("interrupted before the first epoch ended: no checkpoint was written")
        raise KeyboardInterrupt
    if not metrics:  # --epochs 0: the initial weights are the result
        best = {"epoch": 0, "val_rmse_px": math.nan}
        _save(best_path, {"config": cfg.to_json(), "model": model.state_dict(), "best": best, "epoch": 0})
    _plot_curves(out / "curves.png", metrics)
    train_s = sum(m["seconds"] for m in metrics)

    best_state = load_checkpoint(best_path)
    model.load_state_dict(best_state["model"])
    mean, lv = predict_prepared(model, prepared[val_idx], device)
    from .calibration import calibration_summary, fit_sigma_scale

    err = mean - labels[val_idx]
    before = calibration_summary(err, lv)
    scales = [fit_sigma_scale(err[:, k] / np.exp(0.5 * lv[:, k])) for k in range(3)]
    model.set_calibration([2.0 * math.log(s) for s in scales])
    cfg = model.config
    mean, lv = predict_prepared(model, prepared[val_idx], device)
    after = calibration_summary(mean - labels[val_idx], lv)
    say(
        f"calibration on validation: sigma scales {', '.join(f'{s:.2f}' for s in scales)}; within 1 sigma "
        f"{', '.join(f'{100 * c:.0f} %' for c in after['within_1_sigma'])}, within 2 sigma "
        f"{', '.join(f'{100 * c:.0f} %' for c in after['within_2_sigma'])}"
    )
    model = model.cpu().eval()
    refinement = None
    if model.refiner is not None:
        episodes = np.stack([samples.meta["dataset"][val_idx], samples.meta["episode"][val_idx]], 1)
        refinement = calibrate_refinement(
            model, keep_raw["val_all"], labels[val_idx], keep_raw["bias"], labels[bias_idx], say, episodes
        )
        cfg = model.config
    torch.save({"config": cfg.to_json(), "model": model.state_dict()}, out / "model.pt")

    coarse_metrics = {
        "val_rmse_px": dict(zip(LABELS, rmse_px(mean - labels[val_idx]))),
        "val_median_abs_error_px": dict(zip(LABELS, np.median(np.abs(mean - labels[val_idx]), axis=0).tolist())),
    }
    card = {
        "model": cfg.name,
        "architecture": cfg.to_json(),
        "parameters": count_parameters(model),
        "multiply_adds_per_image": multiply_adds(cfg),
        "input": {
            "shape_px": list(cfg.input_shape_px),
            "layout": "(B, 1, H, W) float32 raw DN",
            "sensor_mode": samples.sensor_mode,
            "black_offset_dn": cfg.black_offset_dn,
            "scale_dn": cfg.scale_dn,
            "colour": "mean of R, G, B; a Bayer mosaic as it is",
        },
        "outputs": {"mean_px": list(LABELS), "log_var_px2": [f"log sigma^2 of {k}" for k in LABELS]},
        "datasets": [
            {
                "directory": _portable_path(d),
                "manifest_sha256": sha,
                "valid_samples": int(n),
                "skipped_invalid": int(s),
                "job_complete": c,
            }
            for d, sha, n, s, c in zip(
                samples.directories,
                samples.manifests_sha256,
                np.bincount(samples.meta["dataset"], minlength=len(samples.directories)),
                samples.skipped,
                samples.complete,
            )
        ],
        "split": split,
        "training": {
            "options": _options_json(opts),
            "epochs_run": len(metrics),
            "init": opts.init and _portable_path(opts.init),
            "init_run": init_run,
            "seconds": train_s,
            "images_per_s": float(np.mean([m["images_per_s"] for m in metrics])) if metrics else None,
            "device": str(device),
            "torch": torch.__version__,
            "threads": torch.get_num_threads(),
            "best_epoch": best_state["best"]["epoch"],
            "loss": "Huber on the mean + Gaussian NLL with the mean detached",
        },
        "code_version": {"marsopnav": __version__, "git_commit": git_commit()},
        "final_metrics": (refinement or {}).get("metrics") or coarse_metrics,
        "coarse_metrics": coarse_metrics,
        "calibration": {
            "method": "per-output sigma scale fitted on the validation split to the 1- and 2-sigma coverages",
            "sigma_scale": dict(zip(LABELS, scales)),
            "before": before,
            "after": after,
            "after_grading": "in sample: the scales were fitted on these validation frames",
        },
        "refinement": refinement and {k: v for k, v in refinement.items() if k != "metrics"},
        "notes": samples.notes,
    }
    if opts.export:
        from .export import export_run

        card["export"] = export_run(
            model,
            out,
            keep_raw["val"],
            keep_raw["train"],
            labels[parity_idx],
            quantize=opts.quantize,
            say=say,
            grade_images=keep_raw["val_all"],
            grade_labels_px=labels[val_idx],
        )
    write_json(out / "model_card.json", card)
    say(f"wrote {out / 'model_card.json'}")
    return TrainResult(out, card, metrics)


def _refine_evidence(model: MarsNet, images, batch: int = 32):
    parts = []
    with torch.no_grad():
        for k in range(0, len(images), batch):
            x = torch.from_numpy(np.stack([np.asarray(im, np.float32) for im in images[k : k + batch]]))[:, None]
            parts.append([t.double().numpy() for t in model.refine_evidence(x)])
    return [np.concatenate(p) for p in zip(*parts)]


def calibrate_refinement(
    model: MarsNet, val_images, val_labels, bias_images, bias_labels, say=print, val_episodes=None
) -> dict:
    """Fit the limb refinement's bias correction on training frames (``bias_images``, raw ``(H, W)`` DN, and their
    labels ``(N, 3)``; :func:`marsopnav.model.calibration.fit_bias_correction`), then its error model and output
    offsets on the validation frames (:func:`marsopnav.model.calibration.fit_refinement_error_model`); set them on
    ``model`` and return the model card's ``refinement`` section.

    Its ``metrics`` are out of sample (``val_episodes``, one (dataset, episode) row per validation frame: the
    episodes split into two halves, each half graded with the error model fitted on the other,
    :func:`marsopnav.model.calibration.cross_fitted_outputs`); ``metrics_in_sample`` grade the shipped error model,
    fitted on all validation frames, on those same frames. Without ``val_episodes`` every frame is its own episode.
    """
    from .calibration import (
        calibration_summary,
        cross_fitted_outputs,
        episode_halves,
        fit_bias_correction,
        fit_refinement_error_model,
        refined_outputs,
    )
    from .refine import bias_features

    t0 = time.perf_counter()
    _, _, fit_b, _, _, arc_b = _refine_evidence(model, bias_images)
    bias = fit_bias_correction(bias_labels, fit_b, bias_features(arc_b))
    coarse, coarse_lv, fit, stat, arc_cov, arc = _refine_evidence(model, val_images)
    arc_var = np.diagonal(arc_cov, axis1=1, axis2=2)
    fit = fit - bias_features(arc) @ bias
    truth = np.asarray(val_labels, dtype=np.float64)
    evidence = (coarse, np.exp(coarse_lv), fit, stat, arc_var)
    em = fit_refinement_error_model(truth, *evidence)
    model.set_refine_calibration(
        em["noise_scale"],
        em["floor_px2"],
        em["calibration_log_var"],
        bias.tolist(),
        em["output_floor_px2"],
        em["output_arc_px2"],
        em["output_arc_power"],
    )
    halves = episode_halves(np.arange(len(truth)) if val_episodes is None else val_episodes)

    def graded(mean, lv):
        err = mean - truth
        return {
            "val_rmse_px": dict(zip(LABELS, rmse_px(err))),
            "val_median_abs_error_px": dict(zip(LABELS, np.median(np.abs(err), axis=0).tolist())),
            "val_calibration": calibration_summary(err, lv),
        }

    in_sample = {"grading": "in sample: the shipped error model on the frames it was fitted to"}
    in_sample.update(graded(*refined_outputs(em, *evidence)))
    if np.all(np.bincount(halves, minlength=2) > 0):
        out_of_sample = {
            "grading": "out of sample: each half of the validation episodes with the error model fitted on the other",
            **graded(*cross_fitted_outputs(truth, *evidence, halves)),
        }
    else:  # one validation episode: nothing to grade out of sample
        out_of_sample = {**in_sample, "grading": "in sample: a single validation episode"}
    metrics = {
        **out_of_sample,
        "val_fit_only_rmse_px": dict(zip(LABELS, rmse_px(fit - truth))),
        "val_fit_only_median_abs_error_px": dict(zip(LABELS, np.median(np.abs(fit - truth), axis=0).tolist())),
    }
    seconds = time.perf_counter() - t0
    say(
        f"limb refinement on {len(truth)} validation frames ({seconds:.0f} s): RMSE x, y, r "
        f"{', '.join(f'{v:.2f}' for v in metrics['val_rmse_px'].values())} px (coarse "
        f"{', '.join(f'{v:.2f}' for v in rmse_px(coarse - truth))}), error model: statistical x "
        f"{em['noise_scale']:.3g}, floor {math.sqrt(em['floor_px2'][0]):.2f} px, bias correction fitted on "
        f"{len(bias_labels)} training frames; within 1 / 2 sigma out of sample "
        f"{', '.join(f'{100 * c:.0f}' for c in metrics['val_calibration']['within_1_sigma'])} / "
        f"{', '.join(f'{100 * c:.0f}' for c in metrics['val_calibration']['within_2_sigma'])} %, in sample "
        f"{', '.join(f'{100 * c:.0f}' for c in in_sample['val_calibration']['within_1_sigma'])} / "
        f"{', '.join(f'{100 * c:.0f}' for c in in_sample['val_calibration']['within_2_sigma'])} %"
    )
    return {
        "method": "gradient-weighted horizon fit on the limb (model/refine.py), combined with the coarse circle",
        "iterations": model.config.refine_iterations,
        "bands_px": list(model.config.bands_px),
        "pool": model.config.refine_pool,
        "intrinsics_px": list(model.config.intrinsics_px),
        "noise_scale": em["noise_scale"],
        "floor_px2": em["floor_px2"],
        "calibration_log_var": em["calibration_log_var"],
        "output_floor_px2": em["output_floor_px2"],
        "output_arc_px2": em["output_arc_px2"],
        "output_arc_power": em["output_arc_power"],
        "bias_px": bias.tolist(),
        "bias_frames": int(len(bias_labels)),
        "frames": int(len(truth)),
        "cross_fit_halves_frames": [int((halves == h).sum()) for h in (0, 1)],
        "seconds": seconds,
        "metrics": metrics,
        "metrics_in_sample": in_sample,
    }


def _init_history(state: dict) -> dict | None:
    """What a checkpoint given to ``--init`` says of the run that trained it (its options, epochs, time, best epoch),
    so a card of a fine-tune or a recalibration names its weights' training; None for a bare ``model.pt``."""
    metrics = state.get("metrics")
    if not metrics:
        return None
    return {
        "options": state.get("options"),
        "epochs_run": len(metrics),
        "seconds": float(sum(m["seconds"] for m in metrics)),
        "images_per_s": float(np.mean([m["images_per_s"] for m in metrics])),
        "best": state.get("best"),
        "final_epoch": metrics[-1],
    }


def _options_json(opts: TrainOptions) -> dict:
    d = asdict(opts)
    d["data_dirs"] = [_portable_path(p) for p in opts.data_dirs]
    d["out_dir"] = _portable_path(opts.out_dir)
    return d


def _portable_path(path) -> str:
    """``path`` relative to the working directory when it lies below it (a card that names no machine's folders),
    else absolute."""
    resolved = Path(path).resolve()
    try:
        return str(resolved.relative_to(Path.cwd().resolve()))
    except ValueError:
        return str(resolved)


def _write_metrics(out: Path, metrics: list[dict]) -> None:
    with atomic_path(out / "metrics.jsonl") as tmp:
        tmp.write_text("".join(json.dumps(m) + "\n" for m in metrics))


def _plot_curves(path: Path, metrics: list[dict]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ep = [m["epoch"] for m in metrics]
    fig, ax = plt.subplots(1, 3, figsize=(13, 3.6))
    ax[0].plot(ep, [m["train_loss"] for m in metrics], label="train")
    ax[0].plot(ep, [m["val_loss"] for m in metrics], label="validation")
    ax[0].set(xlabel="epoch", ylabel="Huber + NLL", title="loss")
    ax[0].legend()
    for k, name in zip(LABELS, ("x", "y", "r")):
        ax[1].semilogy(ep, [m[f"val_rmse_{k}"] for m in metrics], label=name)
    ax[1].set(xlabel="epoch", ylabel="px", title="validation RMSE")
    ax[1].legend()
    ax[2].semilogy(ep, [m["lr"] for m in metrics])
    ax[2].set(xlabel="epoch", ylabel="learning rate", title="learning rate")
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=90, format="png")
    plt.close(fig)
