"""
dm_control suite tasks: state observations flattened in the suite's key order, or camera frames.

With ``pixels`` the observation is the rendered RGB frame [3, size, size] (uint8) of the official
DMC code's camera (spec §8: camera 2 for quadruped, 0 otherwise); frames are stacked by the agent's
side (``core.pixels.FrameStack``), as a camera driver would publish them one at a time.
"""

from __future__ import annotations

import atexit
import os
import queue
import threading
from typing import Any, Callable

import numpy as np
from sspg_ros.config import PixelConfig
from sspg_ros.core.contracts import EnvSpec
from sspg_ros.envs.base import Env, EnvError, UnknownTaskError


class DMCEnv(Env):
    """Task ``dmc:<domain>-<task>``: discount 0 at the end is a termination, else a truncation."""

    def __init__(
        self,
        task: str,
        max_episode_steps: int = 1000,
        seed: int | None = None,
        pixels: PixelConfig | None = None,
    ) -> None:
        # Headless by default: without MUJOCO_GL, dm_control tries GLFW and warns that there is no
        # display. Rendering (the demo's GIF) uses EGL.
        os.environ.setdefault('MUJOCO_GL', 'egl')
        if pixels is not None and os.environ['MUJOCO_GL'] == 'disable':
            raise EnvError(f'{task} with pixel observations renders frames, but MUJOCO_GL='
                           "'disable'; set MUJOCO_GL=egl (headless) or glfw")
        from dm_control import suite

        name = task[4:]
        domain, _, task_name = name.partition('-')
        if (domain, task_name.replace('-', '_')) not in suite.ALL_TASKS:
            examples = ', '.join(f'dmc:{d}-{t}' for d, t in list(suite.BENCHMARKING)[:5])
            raise UnknownTaskError(f'unknown dm_control task {task!r}; examples: {examples}')
        self.env = suite.load(domain, task_name.replace('-', '_'), task_kwargs={'random': seed})
        self.max_episode_steps = max_episode_steps
        self.pixels = pixels
        a = self.env.action_spec()
        bounds = tuple(float(x) for x in a.minimum), tuple(float(x) for x in a.maximum)
        if pixels is None:
            obs_dim = sum(int(np.prod(v.shape)) for v in self.env.observation_spec().values())
            self.spec = EnvSpec(task, obs_dim, *bounds)
        else:
            shape = (3, pixels.size, pixels.size)
            self.spec = EnvSpec(task, int(np.prod(shape)), *bounds, obs_shape=shape)
            default_camera = 2 if domain == 'quadruped' else 0
            self.camera = pixels.camera if pixels.camera >= 0 else default_camera
        self.spec.validate()
        self.control_period = float(self.env.control_timestep())
        self._t = 0
        self._renderer: _RenderThread | None = None

    def _flat(self, ts: Any) -> np.ndarray:
        return np.concatenate(
            [np.asarray(v, dtype=np.float64).reshape(-1) for v in ts.observation.values()]
        )

    def frame(self) -> np.ndarray:
        """
        Render the observation camera: [3, size, size] uint8.

        Rendering runs on one thread of its own: an EGL context is current on one thread only,
        and a node steps the task from its executor and from its control thread alike.
        """
        if self._renderer is None:
            self._renderer = _RenderThread()
            frame = self._renderer.call(self._render_frame)  # creates the context
            # free it on its own thread before dm_control's exit hook, registered by that first
            # render, tries to from the main thread (hooks run last-registered first)
            atexit.register(self._free_contexts)
            return frame
        return self._renderer.call(self._render_frame)

    def _render_frame(self) -> np.ndarray:
        size = self.spec.obs_shape[1]
        img = self.env.physics.render(height=size, width=size, camera_id=self.camera)
        return np.ascontiguousarray(img.transpose(2, 0, 1))

    def _observe(self, ts: Any, reward: float, where: str) -> tuple[np.ndarray, float]:
        if self.pixels is None:
            return self.checked(self._flat(ts), reward, where)
        if not np.isfinite(reward):
            raise EnvError(f'{self.spec.task} {where}: reward = {reward} (non-finite)')
        return self.frame(), reward

    def reset(self, seed: int | None = None) -> np.ndarray:
        """Start an episode; a seed re-seeds the task's RandomState."""
        if seed is not None:
            self.env.task.random.seed(seed)
        self._t = 0
        return self._observe(self.env.reset(), 0.0, 'reset')[0]

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool]:
        """Step once; dm_control's own time limit (or ours) is a truncation."""
        ts = self.env.step(np.asarray(action, dtype=np.float64))
        self._t += 1
        obs, reward = self._observe(ts, float(ts.reward or 0.0), f'step {self._t}')
        terminated = bool(ts.last() and ts.discount == 0.0)
        truncated = bool((ts.last() and not terminated) or self._t >= self.max_episode_steps)
        return obs, reward, terminated, truncated

    def rng_state(self) -> Any:
        """State of the task's RandomState as JSON-safe lists."""
        name, keys, pos, has_gauss, cached = self.env.task.random.get_state()
        return [name, keys.tolist(), int(pos), int(has_gauss), float(cached)]

    def set_rng_state(self, state: Any) -> None:
        """Restore ``rng_state()``."""
        name, keys, pos, has_gauss, cached = state
        self.env.task.random.set_state(
            (name, np.asarray(keys, dtype=np.uint32), pos, has_gauss, cached)
        )

    def render(self) -> np.ndarray:
        """RGB frame of camera 0."""
        if self._renderer is not None:  # the observation frames' context lives on that thread
            return self._renderer.call(self.env.physics.render, 240, 320, 0)
        return self.env.physics.render(height=240, width=320, camera_id=0)

    def _free_contexts(self) -> None:
        physics = self.env.physics
        if self._renderer is not None and physics._contexts:  # noqa: SLF001 - dm_control's own
            self._renderer.call(physics._free_rendering_contexts)

    def close(self) -> None:
        """Close the environment, its GL context freed on the thread that made it."""
        self._free_contexts()
        self.env.close()


class _RenderThread:
    """One daemon thread that runs every call made through it (an EGL context's own thread)."""

    def __init__(self) -> None:
        self.jobs: queue.Queue = queue.Queue()
        threading.Thread(target=self._run, name='dmc-render', daemon=True).start()

    def _run(self) -> None:
        while True:
            fn, args, box, done = self.jobs.get()
            try:
                box.append((True, fn(*args)))
            except BaseException as e:  # noqa: B902 - handed back to the caller
                box.append((False, e))
            done.set()

    def call(self, fn: Callable[..., Any], *args: Any) -> Any:
        """Run ``fn(*args)`` on the thread and return its result (or raise its exception)."""
        box: list = []
        done = threading.Event()
        self.jobs.put((fn, args, box, done))
        done.wait()
        ok, value = box[0]
        if not ok:
            raise value
        return value
