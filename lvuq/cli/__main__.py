"""``python -m lvuq.cli``: the ``lvuq`` command."""

from lvuq.cli import run

run()
