"""The evaluation engine: worlds, episodes, metrics, crash-safe results, batch runs, recordings, reports."""

from locomotion.gl import configure_gl

# MuJoCo picks its OpenGL backend when it is first imported; choose a headless one before that happens.
configure_gl()
