"""Offline toolchains that make what the running stack ships: rendered data, training and
evaluation. They import the simulator and the runtime packages; no runtime package imports
them (the ``doorway`` command adds their subcommands by module name, when they are there)."""
