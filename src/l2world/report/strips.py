"""``l2world strips``: ground-truth frames against k-step predictions at chosen context lengths T,
several image world models side by side, as one PNG and one animated GIF (paper Figs. of
example predictions and failure cases).

For each shown trajectory every model streams the true context o_1..o_T once through its
recurrent form; at each T of the list the state is copied and rolled out k steps
autoregressively: the prediction of o_{T+j} is fed back as the next input with the true action
a_{T+j} (``model.as_input``), so the stream itself is never disturbed.
Predicted latents are decoded by the model's frozen VAE. ``pick="worst"`` searches the first
``search`` trajectories and shows those with the lowest PSNR averaged over models, T and k
(the largest errors, as in the paper's failure-case figure); ``pick="first"`` shows the first.

Writes ``OUT/strips__<dataset>.png``, ``.gif`` and ``.json`` (what was shown, per-frame PSNR and
the command); ``l2world report`` embeds them when they sit in or under a results directory.
"""

from __future__ import annotations

import shlex
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch
from PIL import Image, ImageDraw, ImageFont

from l2world.data.format import ShardedDataset, write_json_atomic
from l2world.data.spec import env_table_of, spec_of
from l2world.errors import L2WorldError
from l2world.models.base import WorldModel, copy_state
from l2world.models.vae import frames_to_input, psnr
from l2world.data.batches import gather, to_tensors
from l2world.runs import load_run



class StripsError(L2WorldError):
    """Strips asked of a model or dataset that has no frames to show, or an impossible T, k."""


@dataclass(frozen=True, kw_only=True)
class StripsConfig:
    t: tuple[int, ...] = (1, 100, 1000)  # context lengths T (those with T + k steps in the data)
    k: int = 8  # horizons 1..k of the autoregressive rollout
    n: int = 2  # trajectories shown
    pick: str = "worst"  # "worst": lowest mean PSNR among the searched; "first": the first n
    search: int = 64  # trajectories searched for the worst cases (the first of the set)
    batch_size: int = 16  # trajectories per model pass
    tile: int = 64  # minimum tile side in pixels (frames are upscaled by an integer factor)

    def __post_init__(self):
        if self.k < 1 or self.n < 1 or self.search < 1 or self.batch_size < 1:
            raise StripsError(f"strips: k, n, search and batch size must be >= 1, got k={self.k} "
                              f"n={self.n} search={self.search} batch={self.batch_size}")
        if not self.t or min(self.t) < 1:
            raise StripsError(f"strips: context lengths T must be >= 1, got {list(self.t)}")
        if self.pick not in ("worst", "first"):
            raise StripsError(f"strips: pick must be 'worst' or 'first', got {self.pick!r}")


def _at(x: dict, t: int) -> dict:
    return {k: v[:, t] for k, v in x.items()}


class Pictures:
    """How observations become pictures [N, 3, H, W] in [0, 1]: frames as they are, predicted
    latents through the model's frozen VAE; on a top-down raw set (``generate maze --view
    topdown-raw``) the vector is the window's cell colours, one pixel per cell."""

    def __init__(self, spec, manifest: dict, where: str = "dataset"):
        cfg = manifest.get("config", {})
        self.key = spec.obs_key
        self.window = None
        if spec.obs_kind == "raw" and cfg.get("view") == "topdown-raw":
            self.window = int(cfg["window"])
        elif spec.obs_kind != "image":
            raise StripsError(f"{where}: strips need a frame set (observation kind image) or a "
                              f"top-down raw maze set, this one holds {spec.obs_kind} "
                              "observations")

    @classmethod
    def frames(cls) -> "Pictures":
        """An image set's frames (key ``frames``)."""
        p = cls.__new__(cls)
        p.key, p.window = "frames", None
        return p

    def _cells(self, o: torch.Tensor) -> torch.Tensor:
        w = self.window
        return o.reshape(len(o), w, w, 3).movedim(-1, 1).float()

    def truth(self, x: dict, t: int) -> torch.Tensor:
        v = x[self.key][:, t]
        return frames_to_input(v) if self.window is None else self._cells(v)

    def predicted(self, model: WorldModel, pred, x_t: dict) -> torch.Tensor:
        if self.window is None:
            return model.vae.decode(pred)
        return self._cells(model.as_input(pred, x_t)[self.key]).clamp(0, 1)

    def stored(self, arr: np.ndarray) -> np.ndarray:
        """Stored observations [..., obs] -> uint8 pictures [..., H, W, 3]."""
        if self.window is None:
            return arr
        w = self.window
        return (np.clip(arr, 0, 1) * 255).round().astype(np.uint8).reshape(
            *arr.shape[:-1], w, w, 3)


@torch.no_grad()
def rollouts(model: WorldModel, x: dict, ts, k: int, pictures: Pictures | None = None
             ) -> tuple[np.ndarray, np.ndarray]:
    """Forked k-step rollouts of whole trajectories x {key: [N, L, ...]} (L >= max(ts) + k):
    (frames uint8 [N, len(ts), k, H, W, 3] of the predictions of o_{T+1..T+k},
    psnr [N, len(ts), k] against the true frames), one stream of the context per trajectory.
    ``pictures``: how observations are drawn (default: an image set's frames)."""
    ts = sorted(ts)
    if pictures is None:
        pictures = Pictures.frames()
    frames, scores, state = [], [], None
    for t in range(ts[-1]):
        pred, state = model.step(_at(x, t), state)
        if t + 1 not in ts:
            continue
        T, p, s = t + 1, pred, copy_state(state)
        per_k, per_psnr = [], []
        for j in range(k):
            img = pictures.predicted(model, p, _at(x, T + j - 1))
            per_psnr.append(psnr(img, pictures.truth(x, T + j)))
            per_k.append((img.clamp(0, 1) * 255).round().to(torch.uint8).movedim(-3, -1))
            if j + 1 < k:
                p, s = model.step(model.as_input(p, _at(x, T + j)), s)
        frames.append(torch.stack(per_k, 1))
        scores.append(torch.stack(per_psnr, 1))
    return (torch.stack(frames, 1).cpu().numpy(),
            torch.stack(scores, 1).float().cpu().numpy().astype(np.float64))


def _load(runs, spec, pictures: Pictures):
    models = []
    for run in runs:
        model, meta = load_run(run)
        if pictures.window is None and getattr(model, "vae", None) is None:
            raise StripsError(f"{run}: model {model.name} predicts no frames (strips are for "
                              "image models, e.g. l2world-image)")
        models.append((Path(run), model, meta, list(model.eval_keys(spec))))
    return models


def _trajectories(ds, idx, length, keys, env_key=None):
    """(the batch of ``keys``, the env of each trajectory: its ``env_key``, else its index)."""
    b = gather(ds, idx, np.zeros(len(idx), dtype=np.int64), length,
               keys + [env_key] if env_key else keys)
    env = b.pop(env_key) if env_key else idx
    return b, env


def _model_pass(model, ds, idx, length, keys, ts, k, batch_size, pictures):
    frames, scores = [], []
    for a in range(0, len(idx), batch_size):
        b, _ = _trajectories(ds, idx[a:a + batch_size], length, keys)
        x = model.prepare_inputs(to_tensors(b, next(model.parameters()).device))
        f, s = rollouts(model, x, ts, k, pictures)
        frames.append(f), scores.append(s)
    return np.concatenate(frames), np.concatenate(scores)


def strips(runs, dataset: str | Path, out: str | Path, cfg: StripsConfig = StripsConfig()
           ) -> Path:
    """Write the PNG, GIF and JSON of ``cfg`` for ``runs`` on the frame set ``dataset``;
    returns the JSON's path."""
    ds = ShardedDataset(dataset)
    spec = spec_of(ds.manifest, f"{dataset}/manifest.json")
    pictures = Pictures(spec, ds.manifest, str(dataset))
    models = _load(runs, spec, pictures)
    L = int(ds.shards[0].arrays[spec.obs_key].shape[1])
    ts = sorted({t for t in cfg.t if t + cfg.k <= L})
    if not ts:
        raise StripsError(f"{dataset}: trajectories of {L} steps hold no T in {list(cfg.t)} "
                          f"with k={cfg.k} true frames after it (T + k <= {L})")
    if len(ts) < len(set(cfg.t)):
        print(f"note: T in {sorted(set(cfg.t) - set(ts))} skipped: T + k > {L} steps")
    length = ts[-1] + cfg.k
    searched = np.arange(min(len(ds), cfg.search if cfg.pick == "worst" else cfg.n))
    passes = [_model_pass(m, ds, searched, length, ks, ts, cfg.k, cfg.batch_size, pictures)
              for _, m, _, ks in models]
    mean_psnr = np.mean([s.mean(axis=(1, 2)) for _, s in passes], axis=0)  # [N]
    order = np.argsort(mean_psnr, kind="stable") if cfg.pick == "worst" else searched
    chosen = np.sort(order[:cfg.n]) if cfg.pick == "first" else order[:cfg.n]
    truth, env = _trajectories(ds, searched[chosen], length, [spec.obs_key],
                               env_table_of(ds.manifest, ds.root).key)
    truth = np.stack([pictures.stored(truth[spec.obs_key][:, t:t + cfg.k]) for t in ts],
                     1)  # [n, nT, k, H, W, 3]
    names = [r.name for r, *_ in models]
    preds = [f[chosen] for f, _ in passes]
    cases = [{"trajectory": int(searched[c]), "env_id": _plain(env[i]),
              "mean_psnr": float(mean_psnr[c]),
              "psnr": {n: np.round(s[c], 3).tolist() for n, (_, s) in zip(names, passes)}}
             for i, c in enumerate(chosen)]
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    stem = f"strips__{ds.manifest['name']}"
    scale = max(1, -(-cfg.tile // truth.shape[-2]))
    strip_png(truth, preds, names, ts, cases, scale).save(out / f"{stem}.png")
    frames = strip_gif_frames(truth, preds, names, ts, scale)
    frames[0].save(out / f"{stem}.gif", save_all=True, append_images=frames[1:], duration=600,
                   loop=0)
    info = {"dataset": ds.manifest["name"], "dataset_path": str(Path(dataset).resolve()),
            "runs": [{"run": str(r.resolve()), "name": r.name, "model_name": m.name,
                      "checkpoint": meta["checkpoint"]} for r, m, meta, _ in models],
            "config": asdict(cfg), "t": ts, "k": cfg.k, "searched": len(searched),
            "cases": cases, "png": f"{stem}.png", "gif": f"{stem}.gif",
            "command": strips_command(runs, dataset, out, cfg)}
    write_json_atomic(out / f"{stem}.json", info)
    return out / f"{stem}.json"


def _plain(v):
    return v.item() if hasattr(v, "item") else v


def strips_command(runs, dataset, out, cfg: StripsConfig) -> str:
    args = ["l2world", "strips", "--run", *map(str, runs), "--dataset", str(dataset),
            "--t", *map(str, cfg.t), "--k", str(cfg.k), "--n", str(cfg.n), "--pick", cfg.pick,
            "--search", str(cfg.search), "--out", str(out)]
    return shlex.join(args)


# Drawing: tiles are frames upscaled by an integer factor (nearest neighbour, so pixels stay
# pixels); labels in Pillow's built-in font.
PAD, GAP, LABEL_W, HEAD_H, SCORE_H = 4, 12, 110, 16, 13
BG, FG, DIM = (255, 255, 255), (20, 20, 20), (110, 110, 110)


def _font(size: int = 11):
    return ImageFont.load_default(size=size)


def _tile(frame: np.ndarray, scale: int) -> Image.Image:
    img = Image.fromarray(frame)
    return img.resize((img.width * scale, img.height * scale), Image.NEAREST)


def strip_png(truth, preds, names, ts, cases, scale: int) -> Image.Image:
    """One block per case: a header, then the ground truth and each model's predictions (rows),
    with k tiles per context length T (column groups) and each predicted tile's PSNR below it.
    truth [n, nT, k, H, W, 3]; preds: per model the same shape."""
    n, nT, k, H, W = truth.shape[:5]
    th, tw = H * scale, W * scale
    group_w = k * (tw + PAD) - PAD
    width = LABEL_W + nT * group_w + (nT - 1) * GAP + 2 * PAD
    row_h = th + SCORE_H
    block_h = 2 * HEAD_H + th + PAD + len(preds) * (row_h + PAD) + GAP
    canvas = Image.new("RGB", (width, n * block_h + PAD), BG)
    draw, font, small = ImageDraw.Draw(canvas), _font(11), _font(9)
    for c, case in enumerate(cases):
        y = c * block_h + PAD
        draw.text((PAD, y), f"trajectory {case['trajectory']} (env {case['env_id']}): "
                  f"mean PSNR {case['mean_psnr']:.1f} dB over models, T and k", fill=FG,
                  font=font)
        y += HEAD_H
        for i, t in enumerate(ts):
            x0 = LABEL_W + i * (group_w + GAP)
            draw.text((x0, y), f"T = {t}, k = 1 .. {k}", fill=DIM, font=small)
        y += HEAD_H
        rows = [("ground truth", truth[c], None)] + [
            (name, p[c], case["psnr"][name]) for name, p in zip(names, preds)]
        for label, frames, score in rows:
            draw.text((PAD, y + th // 2 - 6), label[:18], fill=FG, font=font)
            for i in range(nT):
                for j in range(k):
                    x = LABEL_W + i * (group_w + GAP) + j * (tw + PAD)
                    canvas.paste(_tile(frames[i, j], scale), (x, y))
                    if score is not None:
                        draw.text((x, y + th + 1), f"{score[i][j]:.1f}", fill=DIM, font=small)
            y += (th if score is None else row_h) + PAD
    return canvas


def strip_gif_frames(truth, preds, names, ts, scale: int) -> list[Image.Image]:
    """One GIF frame per horizon k: per case, the ground truth and each model (rows) at every
    T (columns)."""
    n, nT, k, H, W = truth.shape[:5]
    th, tw = H * scale, W * scale
    rows = 1 + len(preds)
    width = LABEL_W + nT * (tw + PAD) + PAD
    height = HEAD_H * 2 + n * (rows * (th + PAD) + GAP)
    font = _font(11)
    out = []
    for j in range(k):
        img = Image.new("RGB", (width, height), BG)
        draw = ImageDraw.Draw(img)
        draw.text((PAD, PAD), f"k = {j + 1}", fill=FG, font=font)
        for i, t in enumerate(ts):
            draw.text((LABEL_W + i * (tw + PAD), HEAD_H + 2), f"T={t}", fill=DIM, font=font)
        y = 2 * HEAD_H
        for c in range(n):
            for label, frames in [("ground truth", truth[c])] + [
                    (name, p[c]) for name, p in zip(names, preds)]:
                draw.text((PAD, y + th // 2 - 6), label[:18], fill=FG, font=font)
                for i in range(nT):
                    img.paste(_tile(frames[i, j], scale), (LABEL_W + i * (tw + PAD), y))
                y += th + PAD
            y += GAP
        out.append(img.convert("P", palette=Image.ADAPTIVE, colors=255))
    return out
