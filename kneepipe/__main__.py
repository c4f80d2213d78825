"""``python -m kneepipe`` is the ``kneepipe`` command."""

from .cli import main

main()
