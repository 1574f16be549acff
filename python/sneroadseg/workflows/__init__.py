"""The application layer: what a user runs, built on the library around it.

``data`` (KITTI-layout frames -> network samples), ``train``, ``predict``
and ``demo``. The library (``calib``, ``io``, ``normals``, ``kitti``,
``depth``, ``synth``, ``model``) never imports from here; the command line
(``sneroadseg.cli``) calls these. Nothing is imported eagerly: ``train``
and ``predict`` need torch.
"""
