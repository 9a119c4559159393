"""``l2world train-vae`` and ``l2world encode`` (stage 1 of the image world model; docs/vae.md).
Thin: parses arguments and calls ``train.vae`` and ``train.encode``."""

from __future__ import annotations

import argparse


def _train_vae(a: argparse.Namespace) -> None:
    from l2world.train.vae import train_vae_from_args
    print(f"vae run ready: {train_vae_from_args(a)}")


def _encode(a: argparse.Namespace) -> None:
    from l2world.train.encode import encode_from_args
    print(f"latent store ready: {encode_from_args(a)}")


_ENCODE = "l2world.train.encode:encode_dataset."


def add_parser(subparsers) -> None:
    """Add ``train-vae`` and ``encode`` to the l2world subparsers."""
    from l2world.cli_help import LazyHelp, default_help

    def presets():
        from l2world.train.vae_config import PRESETS
        return ", ".join(PRESETS)
    t = subparsers.add_parser("train-vae", help="stage 1: train the ResNet VAE on a frame set")
    t.add_argument("--dataset", required=True, metavar="DIR", help="an image (maze) frame set")
    t.add_argument("--out", required=True, metavar="RUN",
                   help="run directory (resumes if it exists)")
    t.add_argument("--preset", nargs="+", default=["cpu32"],
                   help=LazyHelp("stacked presets, later win: {}", presets))
    t.add_argument("--set", nargs="*", action="extend", default=[], metavar="KEY=VALUE",
                   help="override VAETrainConfig fields")
    t.add_argument("--max-steps", type=int, help="optimizer steps budget")
    t.add_argument("--no-progress", action="store_true", help="no progress bar")
    t.set_defaults(func=_train_vae)

    e = subparsers.add_parser("encode", help="a frame set through a trained VAE: a latent store")
    e.add_argument("--vae", required=True, metavar="RUN", help="train-vae run dir or checkpoint")
    e.add_argument("--dataset", required=True, metavar="DIR", help="the frame set to encode")
    e.add_argument("--out", required=True, metavar="DIR",
                   help="latent store (resumes if it exists)")
    e.add_argument("--batch-size", type=int, help=default_help(
        "frames per encoder call (default {})", _ENCODE + "batch_size"))
    e.add_argument("--device", help=default_help("cpu, cuda, cuda:N or auto (default {})",
                                                 _ENCODE + "device"))
    e.add_argument("--threads", type=int, help=default_help(
        "torch threads (0: torch's default; 1 is faster on a busy machine; default {})",
        _ENCODE + "threads"))
    e.add_argument("--no-progress", action="store_true", help="no progress bar")
    e.set_defaults(func=_encode)
