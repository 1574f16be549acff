"""Synthetic RGB-D road scenes with exact ground truth (see docs/synth.md).

A pure-NumPy ray caster of analytic road scenes: every pixel gets its exact
z-depth, its exact surface normal (camera frame, facing the camera) and its
freespace label; sets are written in the KITTI road layout.

>>> from sneroadseg.synth import SceneConfig, sample_scene, render
>>> frame = render(sample_scene(1, SceneConfig(size=(208, 64))))
>>> frame.rgb.shape, frame.normals.shape
((64, 208, 3), (64, 208, 3))
"""
from .noise import apply_depth_noise
from .raycast import Hits
from .render import STEREO_BASELINE, Frame, calib_of, pixel_rays, render, render_right
from .scene import DEPTH_NOISE_MODELS, Scene, SceneConfig, sample_scene


def write_dataset(*args, **kwargs):
    """Write a scene set in the KITTI road layout; see :func:`sneroadseg.synth.writer.write_dataset`."""
    from .writer import write_dataset as _write
    return _write(*args, **kwargs)


__all__ = ["SceneConfig", "Scene", "sample_scene", "render", "Frame", "Hits", "apply_depth_noise",
           "write_dataset", "pixel_rays", "calib_of", "DEPTH_NOISE_MODELS", "render_right", "STEREO_BASELINE"]
