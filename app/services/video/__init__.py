"""The video use cases: an upload (:mod:`uploads`), its analysis runs and sampled frames (:mod:`runs`), running
one (:mod:`execution`, the ``video`` job), what a run leaves for the viewer (:mod:`outputs`: the timeline and the
remembered risk) and the corrections of its frames (:mod:`frames`)."""
