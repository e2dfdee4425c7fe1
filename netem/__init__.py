"""netem: the DSRC / V2X link emulator: a pure link model and one shared radio channel per
cell, applied to real bytes (README.md, "Layout"; docs/link.md).

The vehicles around one roadside unit share one medium: their uplinks and the edge's
downlinks contend for it, so ``k`` vehicles sending at once each take about ``k`` times as
long. Modules, inside out:

- ``profile`` (``LinkProfile``: 802.11p PHY/MAC parameters, latency, loss, queue, 1609.4
  channel access; ``GilbertElliott``), ``presets`` (``PROFILES``, ``get_profile``),
  ``model`` (pure equations: frame airtime, Bianchi contention, ``predict``, goodput,
  vehicles per channel), ``medium`` (the shared medium as a seeded discrete-event
  simulation in virtual time);
- ``channel`` (``SharedChannel``: the medium in real time for asyncio, ``Transfer``),
  ``transport`` (``LinkTransport``, an httpx transport), ``proxy`` (``LinkProxy``, the
  shaping TCP proxy), ``tc`` (kernel rate shaping between network namespaces, Linux, root);
- ``errors`` (the ``LinkError`` tree), ``cli`` (``netem proxy | tc | profiles``).

``netem`` imports neither ``fcooper`` nor the services; ``vehicle_client`` imports it::

    channel = SharedChannel(get_profile("dsrc-6"), random.Random(seed))   # one per cell
    transport = LinkTransport(channel, sender="car0")                     # one per vehicle
    response.extensions["netem"]["uplink"].total_s                        # a Transfer (s)
"""

from netem.channel import SharedChannel, Transfer
from netem.errors import LinkError, QueueFullError, TcError, UnknownProfileError
from netem.model import Prediction, goodput_bps, predict, vehicles_per_channel
from netem.presets import PROFILES, get_profile
from netem.profile import GilbertElliott, LinkProfile
from netem.proxy import LinkProxy
from netem.transport import LinkTransport

# The project's version (pyproject.toml, as fcooper.__version__): netem imports nothing of fcooper.
__version__ = "0.1.0"

__all__ = [
    "PROFILES",
    "GilbertElliott",
    "LinkError",
    "LinkProfile",
    "LinkProxy",
    "LinkTransport",
    "Prediction",
    "QueueFullError",
    "SharedChannel",
    "TcError",
    "Transfer",
    "UnknownProfileError",
    "__version__",
    "get_profile",
    "goodput_bps",
    "predict",
    "vehicles_per_channel",
]
