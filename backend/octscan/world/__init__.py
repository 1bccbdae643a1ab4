"""The world a scan runs in: physics shared by the kinematic simulation and the digital twin.

The tissue plane and the desired paths on it (:mod:`~octscan.world.scene`), the printed board
on it (:mod:`~octscan.world.tissue_board`), the contact state from geometry
(:mod:`~octscan.world.contact_model`), the true robot with its model errors and backlash
(:mod:`~octscan.world.true_robot`, :mod:`~octscan.world.model_errors`,
:mod:`~octscan.world.disturbance`), and the OCT B-scan's layout, tissue layers and display
(:mod:`~octscan.world.oct_settings`, :mod:`~octscan.world.oct_tissue`,
:mod:`~octscan.world.oct_display`).

Why a package of its own: ``sim`` (the kinematic simulation), ``twin`` (the bridge's synthetic
sensors) and ``viz`` (the 3D view) all need this physics and geometry; living in ``sim`` or
``twin`` it made the twin and the view import the simulator. It imports only ``kinematics``,
``control.contact_state``, ``config`` and ``types``; nothing here imports ``sim``, ``twin``,
``scan`` or anything above them.
"""
