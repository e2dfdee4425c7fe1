"""The link emulator's errors: one tree, mapped to exit codes once (in ``cli``)::

    LinkError                    anything the emulator refuses
     ├── UnknownProfileError     a preset name that is not in PROFILES (also a ValueError);
     │                           the message names the valid choices (the CLI exits 2)
     ├── QueueFullError          a sender's radio queue (``LinkProfile.queue_bytes``) cannot
     │                           take the transfer: it is refused whole, as a full interface
     │                           queue tail-drops (the httpx transport raises it as
     │                           ``httpx.WriteError``)
     └── TcError                 ``netem tc``: not permitted here (not root, no network
                                 namespaces, no htb) or a ``tc``/``ip`` command failed

``netem`` imports nothing of ``fcooper`` (README.md, "Layout"), so the tree is its own.
"""

from __future__ import annotations

__all__ = ["LinkError", "QueueFullError", "TcError", "UnknownProfileError"]


class LinkError(Exception):
    """Base of every error the link emulator raises on purpose."""


class UnknownProfileError(LinkError, ValueError):
    """A link preset name that does not exist; the message lists the presets."""


class QueueFullError(LinkError):
    """A transfer that would overflow its sender's bounded radio queue (tail drop)."""


class TcError(LinkError):
    """The kernel path (network namespaces + htb) is not available or a command failed."""
