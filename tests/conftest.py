"""Shared test setup. MuJoCo chooses its OpenGL backend when first imported, and test modules import it in
collection order: pick a headless backend (EGL, else OSMesa) before any of them does."""

from locomotion.gl import configure_gl

configure_gl()
