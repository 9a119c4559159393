"""One module per ``l2world`` command that has no home of its own: each holds the command's
``add_parser(subparsers)`` and the thin function it runs (arguments in, a package call out).
Commands that live next to their code (``theory``, ``train-vae``, ``verify``, ...) keep their
``add_parser`` there; ``l2world.cli.COMMANDS`` lists them all. Nothing here imports torch or
numba at module level, so building the parser stays cheap."""
