"""Suite-wide setup: choose the headless GL backend before any test module imports mujoco, and (ci_skips) make
every skip a failure when the CI environment variable is set."""

from harnesswam.envs.tabletop.render import select_gl_backend

pytest_plugins = ("ci_skips", "vlm_fake")  # vlm_fake: the `vlm_server` fixture

select_gl_backend(required=False)
