"""``l2world demo [cartpole|maze]``: the paper's experiments end to end on the CPU
(``l2world.demo``, ``l2world.demo_maze``)."""

from __future__ import annotations

from l2world.cli_help import default_help, given


def run(a) -> None:
    """Only the flags given are passed on: the defaults are those of ``demo``, ``demo_maze``
    and ``dry_run``. A flag of the other family is ignored."""
    kw = given(a, {"out": "out", "scale": "scale", "set": "overrides", "seed": "seed",
                   "workers": "workers"})
    if a.family == "maze":
        kw.update(given(a, {"plan": "plan", "threads": "threads"}),
                  with_baselines=a.with_baselines)
        if a.dry_run:
            from l2world.plan_resources import dry_run
            dry_run(**kw, json_path=a.json)
            return
        from l2world.demo_maze import demo_maze
        demo_maze(**kw, progress=not a.no_progress)
        return
    from l2world.commands.train import presets
    from l2world.demo import demo
    kw.update(given(a, {"eval_scale": "eval_scale"}),
              **({"presets": presets(a.preset)} if a.preset else {}))
    demo(**kw, progress=not a.no_progress, diagnostics=not a.no_diagnostics)


def add_parser(sub) -> None:
    d = sub.add_parser("demo", help="the ICL demos end to end on the CPU: cart-pole (default) "
                       "or maze")
    d.add_argument("family", nargs="?", default="cartpole", choices=["cartpole", "maze"])
    d.add_argument("--out", default=None, metavar="DIR",
                   help="output directory (default: demo-out, or demo-maze for the maze demo)")
    d.add_argument("--scale", type=float, default=None,
                   help="training-set scale (cart-pole: 1/16 of the paper's sets; maze: 1 = "
                   "the plan's frames and steps)")
    d.add_argument("--eval-scale", type=float,
                   help=default_help("cart-pole: evaluation-set scale (default {})",
                                     "l2world.demo:demo.eval_scale"))
    d.add_argument("--preset", nargs="+", default=None,
                   help="cart-pole: model presets (default: cartpole cpu)")
    d.add_argument("--plan", choices=["cpu", "paper", "tiny", "tiny-frames"],
                   help="maze: cpu (default: the top-down rung as raw cells, this machine), paper "
                   "(first-person, GPU), tiny / tiny-frames (smoke runs)")
    d.add_argument("--threads", type=int, help=default_help(
        "maze: torch threads per stage (default {})", "l2world.demo_maze:demo_maze.threads"))
    d.add_argument("--dry-run", action="store_true",
                   help="maze: print the resource plan (frames, disk, RAM, GPU memory, time per "
                   "stage, each figure's source) and check the disk; runs nothing")
    d.add_argument("--json", metavar="PATH", help="maze, --dry-run: also write the plan as JSON")
    d.add_argument("--no-diagnostics", action="store_true",
                   help="cart-pole: skip the diagnostics stage (checkpoints, shuffle, horizon, "
                   "predictive coding, memory map of the 4-envs and 8k models)")
    d.add_argument("--with-baselines", action="store_true",
                   help="maze: also train and evaluate the dreamer and nwm baselines")
    d.add_argument("--set", nargs="*", action="extend", default=[], metavar="KEY=VALUE")
    d.add_argument("--seed", type=int, help=default_help(
        "of every stage: data, model init, batches (default {})", "l2world.demo:demo.seed"))
    d.add_argument("--workers", type=int, help=default_help(
        "processes: data generation, and maze: models trained side by side (default {})",
        "l2world.demo:demo.workers"))
    d.add_argument("--no-progress", action="store_true", help="no progress bars")
    d.set_defaults(func=run)
