"""Sub-commands of ``mi-hypertex`` beyond ``render`` and ``info``.

Each module named in :data:`COMMANDS` defines ``add_parser(sub, common)``: it adds its
sub-parser(s) to ``sub`` (with ``parents=[common]`` for ``--variant``/``--debug``) and sets
``func`` to a callable ``args -> int``.  Modules import only argparse-level code at import
time; heavy dependencies load inside ``func``.  Errors are raised as
:class:`mi_hypertex.cli.CLIError` (or ``ValueError``) and printed by ``cli.main``.
"""

#: Modules of this package that add sub-commands, in the order of ``--help``.
COMMANDS: tuple[str, ...] = (
    "simulate",
    "animate",
    "fit",
)
