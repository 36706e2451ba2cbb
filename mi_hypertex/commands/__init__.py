"""The sub-commands of ``mi-hypertex`` (the dispatcher is :mod:`mi_hypertex.cli`).

Each module named in :data:`COMMANDS` defines ``add_parser(sub, common)``: it adds its
sub-parser(s) to ``sub`` (with ``parents=[common]`` for ``--variant``/``--debug``) and sets
``func`` to a callable ``args -> int``.  Modules import only argparse-level code at import
time; heavy dependencies load inside ``func``.  The argument types and
:class:`~mi_hypertex.commands._args.CLIError` live in :mod:`._args`; no sub-command imports
:mod:`mi_hypertex.cli`.  Errors are raised as ``CLIError``,
:class:`~mi_hypertex.scene.SceneError` (or ``ValueError``) and printed by ``cli.main``.
"""

#: Modules of this package that add sub-commands, in the order of ``--help``.
COMMANDS: tuple[str, ...] = (
    "render",
    "info",
    "simulate",
    "animate",
    "fit",
    "bake",
)
