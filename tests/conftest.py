"""Suite-wide setup: choose the headless GL backend before any test module imports mujoco."""

from harnesswam.envs.tabletop.render import select_gl_backend

select_gl_backend(required=False)
