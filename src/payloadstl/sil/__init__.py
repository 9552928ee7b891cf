"""Software in the loop: the flight as a ROS 2-compatible node over DDS (Cyclone DDS).

``messages`` (ROS 2 types: standard and the project's ``msg/*.msg``), ``dds`` (the
participant with the shipped loopback configuration, ROS 2's QoS, the topics), ``wire``
(states and commands as messages), ``server`` (``payloadstl sim``), ``node``
(``payloadstl node``: ``RemoteBackend`` under :func:`payloadstl.flight.fly`), ``launch``
(``payloadstl sil``: both, the simulator as a child process). Needs the ``sil`` extra.
"""
