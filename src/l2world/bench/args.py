"""Flags of ``l2world bench gsa`` and ``l2world bench model``; no torch import here, so that
building the CLI parser stays cheap."""

from __future__ import annotations


def _int_list(text: str) -> tuple[int, ...]:
    """"1000,4000" -> (1000, 4000); argparse turns the ValueError into a usage error."""
    return tuple(int(v) for v in text.split(","))


def add_bench_args(parser) -> None:
    """Flags of ``l2world bench gsa`` and ``l2world bench model`` (unset: the bench's default)."""
    ints = _int_list
    add = parser.add_argument
    add("--d-model", type=int, help="gsa, model: width D (default 128)")
    add("--heads", type=int, help="gsa, model: heads H (default 4)")
    add("--slots", type=int, help="gsa, model: GSA slots per head M (default 64)")
    add("--layers", type=int, help="model: layers L (default 4)")
    add("--chunk-size", type=int, help="gsa, model: chunk size C of the chunk form (default 16)")
    add("--seq-len", type=int, help="gsa: one sequence length T (instead of --seq-lens)")
    add("--repeats", type=int, help="gsa, model: timed repeats (default 3 / 5)")
    add("--seq-lens", type=ints, metavar="T,T,...",
        help="gsa, model: training T list (gsa 1000,4000,16000; model 1000,4000,10000)")
    add("--tokens-per-batch", type=int,
        help="gsa, model: training batch B = this // T (gsa 16000, model 8192)")
    add("--threads", type=ints, metavar="N,N",
        help="gsa, model: torch thread counts (gsa 1, model 1,2)")
    add("--variants", type=lambda text: tuple(text.split(",")), metavar="NAME,NAME",
        help="gsa: chunk,chunk-exact,naive,fla-naive,fla,sdpa (default all); frame-store: "
        "candidates whose name holds one of these (default all)")
    add("--device", help="gsa, model: torch device, e.g. cuda (default cpu)")
    add("--compile", dest="compile_gsa", action="store_true",
        help="gsa: also time torch.compile of gsa_chunk (minutes of compiling)")
    add("--max-seconds", type=float, help="model: skip a variant projected slower per call (30)")
    add("--positions", type=ints, metavar="P,P", help="model: inference positions (100,10000)")
    add("--decode-steps", type=int, help="model: steps per inference sample (default 32)")
    add("--no-memory", action="store_true", help="model: skip the peak-RSS subprocesses")
    add("--world-models", type=lambda text: tuple(text.split(",")), metavar="PRESET,PRESET",
        help="model: world-model rows at these presets (cpu, maze-cpu, maze-raw-cpu: the "
        "recall levers; default cpu,maze-cpu)")
    add("--no-world-models", action="store_true",
        help="model: skip L2World vs the dreamer / nwm baselines at the CPU presets")
    add("--dataset", metavar="DIR", help="stage2: the dataset to train on (e.g. a latent store); "
        "frame-store: a first-person frame set")
    add("--model", help="stage2: registered world model (default from the dataset)")
    add("--set", nargs="*", action="extend", default=[], metavar="KEY=VALUE", help="stage2: config overrides")


SIZE_FLAGS = {"d_model": "d_model", "heads": "n_heads", "slots": "n_slots",
              "layers": "n_layers", "chunk_size": "chunk_size", "repeats": "repeats"}


def set_flags(args, names: dict) -> dict:
    """{keyword: value} for the flags in `names` ({flag dest: keyword}) that were given."""
    return {key: getattr(args, flag) for flag, key in names.items()
            if getattr(args, flag, None) is not None}
