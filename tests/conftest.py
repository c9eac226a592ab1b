"""Test-wide settings: headless rendering for pygame (render_mode="human" under check_env)."""

import os

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
os.environ.setdefault("SDL_AUDIODRIVER", "dummy")
