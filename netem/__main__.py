"""``python -m netem`` is the ``netem`` command."""

from netem.cli import main

main()
