"""``l2world train``: one world model on one dataset (docs/model.md, run_config.py)."""

from __future__ import annotations

from l2world.cli_help import model_names_help


def presets(items) -> list[str]:
    """``--preset a,b c`` -> [a, b, c]."""
    return [p for item in items for p in item.split(",") if p]


def train_config(a):
    """The run config of parsed ``train`` arguments: the dataset's default model, the model's
    default preset, then --set and the budget flags."""
    from l2world.data.format import ShardedDataset
    from l2world.data.spec import spec_of
    from l2world.models.base import default_model_for, get_model
    from l2world.run_config import build_run_config
    model = a.model or default_model_for(spec_of(ShardedDataset(a.dataset).manifest,
                                                 f"{a.dataset}/manifest.json"))
    overrides = list(a.set)
    for flag, key in ((a.max_steps, "max_steps"), (a.epochs, "epochs"), (a.threads, "threads")):
        if flag is not None:
            overrides.append(f"{key}={flag}")
    if a.compile:
        overrides.append("compile=true")
    return build_run_config(model, presets(a.preset or [get_model(model).default_preset]),
                            overrides)


def run(a) -> None:
    from l2world.train.trainer import train
    path = train(train_config(a), a.dataset, a.out, progress=not a.no_progress)
    print(f"run ready: {path}")


def add_parser(sub) -> None:
    from l2world.run_config import PRESETS
    t = sub.add_parser("train", help="train a world model on a dataset")
    t.add_argument("--dataset", required=True, metavar="DIR")
    t.add_argument("--out", required=True, metavar="RUN",
                   help="run directory (resumes if it exists)")
    t.add_argument("--model", help=model_names_help("registered world model: {} (default: "
                   "chosen from the dataset's observation kind: raw -> l2world-raw, latent -> "
                   "l2world-image)"))
    t.add_argument("--preset", nargs="+", default=None,
                   help=f"stacked presets, later win: {', '.join(PRESETS)}, each with the "
                   "model's own sizes (default: the model's default_preset, its paper scale: "
                   "cartpole or maze-paper)")
    t.add_argument("--set", nargs="*", action="extend", default=[], metavar="KEY=VALUE",
                   help="override config fields: section.key or a bare key (sections data, "
                   "model, optim, runtime; see run_config.py)")
    t.add_argument("--max-steps", type=int, help="optimizer steps budget")
    t.add_argument("--epochs", type=float, help="epochs budget (if max_steps is 0)")
    t.add_argument("--threads", type=int, help="torch threads")
    t.add_argument("--compile", action="store_true", help="torch.compile the model")
    t.add_argument("--no-progress", action="store_true", help="no progress bars")
    t.set_defaults(func=run)
