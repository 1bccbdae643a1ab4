"""The closed loop of a scan, shared by ``sim run``, the service, its path check and replay.

What a scan is built from (:mod:`~octscan.scan.scenario`), where its observations come from
(:mod:`~octscan.scan.sensing`: the sensing protocol, ``perception.mode: model``;
:mod:`~octscan.scan.image_sensing`: ``perception.mode: images``), the in-process kinematic robot
(:mod:`~octscan.scan.kinematic_sim`), the probe from a twin's ground truth
(:mod:`~octscan.scan.ground_truth`), Algorithm 1 one step at a time
(:mod:`~octscan.scan.stepper`), its record (:mod:`~octscan.scan.result`) and its metrics
(:mod:`~octscan.scan.metrics`).

Why a package of its own: the stepper used to live in ``sim/runner.py``, so the service (and
through the scenario the twin) imported the simulator, and ``sim.runner``, ``sim.image_sensing``
and ``sim.bridge_plant`` imported each other. Here it sits below its users: it imports
``world``, ``perception``, ``control``, ``kinematics`` and ``bridge.messages``, never ``sim``,
``twin``, ``service`` or ``viz``. The plants that need a twin (in process or over zenoh) are
chosen and injected by ``sim`` (:func:`octscan.sim.runner.make_sensor_plant`) or the service.
"""
