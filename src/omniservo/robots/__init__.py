"""Robots carrying the sensor or the target: arms from their URDF through Pinocchio
(:mod:`~omniservo.robots.models`), a unicycle base (:mod:`~omniservo.robots.unicycle`), the
plant that drives them in joint space (:mod:`~omniservo.robots.plant`) with its redundancy
and joint-limit strategies (:mod:`~omniservo.robots.redundancy`, :mod:`~omniservo.robots.qp`).
Needs the ``robots`` extra (``pip install 'omniservo[robots]'``)."""
