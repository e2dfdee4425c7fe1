"""The offline lab: everything that trains, evaluates and inspects the runtime core.

Nothing in the runtime core (``geometry``, ``frames``, ``voxel``, ``model``, ``fusion``,
``codec``, ``reducers``, ``vehicle``, ``edge``, ``cooperative``) imports this package; the
lab imports the core. Modules:

- ``samples``, ``datasets``: receiver samples and their ground truth (docs/evaluation.md), simulated
  splits cached on disk;
- ``fused_inputs``, ``train``: fused training (every mode, one set of weights);
- ``metrics``, ``evaluate``, ``report``: the evaluation protocol and ``fcooper evaluate``;
  ``recall``: which cars are missed, by parked or moving, bumper gap, range and height;
- ``channels``: spatial channel ranking (``fcooper rank-channels``) and the feature bounds an
  edge checks frames against (``fcooper feature-bounds``);
- ``inspection``, ``bev``: what a frame directory holds and its bird's-eye view;
- ``machine``: the machine a measurement ran on and the benchmark scripts' plumbing;
- ``demo``, ``demo_plot``: ``fcooper demo`` (edge, link and fleet as processes) and its picture;
- ``fuzz``: damaged wire frames for the edge's fuzz;
- ``services``: ``redis-server`` and an nginx balancer on loopback, for the tests and
  ``benchmarks/scale.py``.
"""
