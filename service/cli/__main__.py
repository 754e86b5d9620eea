"""``python -m service.cli``: the same as the ``calwatch`` command."""

from service.cli import main

main()
