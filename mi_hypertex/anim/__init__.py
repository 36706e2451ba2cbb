"""Direct animation (paper §4.1): keyframed parameters and morphs (:mod:`.timeline`),
frame ranges rendered to EXR/PNG/video with per-frame statistics (:mod:`.frames`), and
frames farmed out as Ray tasks (:mod:`.farm`, needs the ``anim`` extra)."""

from .frames import FrameJob, FrameRenderer, KernelCounter, frame_seed, render_animation
from .timeline import (INTERPOLATIONS, BoundTimeline, Timeline, TimelineError, Track,
                       parse_frames, resolve, side_file)

__all__ = ["FrameJob", "FrameRenderer", "KernelCounter", "frame_seed", "render_animation",
           "INTERPOLATIONS", "BoundTimeline", "Timeline", "TimelineError", "Track",
           "parse_frames", "resolve", "side_file"]
