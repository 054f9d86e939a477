#!/usr/bin/env python3
"""The Python side of the Gymnasium plant backend (`plant.backend = "gymnasium"`).

The Rust plant starts this script, owns the control loop and only asks it to reset and step one
Gymnasium environment. Requests and replies travel over iceoryx2 publish-subscribe services that
the plant has created (the same transport as the rest of the stack), each followed by a wake-up
event so that neither side polls.

Handshake: the first line on standard output is one JSON object. `{"ok": true, ...}` describes
the environment's spaces and time step; `{"ok": false, "kind": ..., "message": ...}` says why it
cannot serve (the process then exits with status 2). `--describe` prints that line and exits
without opening any channel.

Install what it needs with the pinned line the README gives:
    pip install -r python/requirements-gym.txt
"""

import argparse
import ctypes
import importlib
import json
import math
import os
import sys
import traceback

# Capacities of the payloads; they must equal src/plant/gymnasium/messages.rs.
MAX_OBS = 32
MAX_ACTION = 16
MAX_MESSAGE = 512

REQUEST_RESET = 1
REQUEST_STEP = 2
REQUEST_CLOSE = 3

STATUS_OK = 0
STATUS_ERROR = 1

INSTALL_LINE = "pip install -r python/requirements-gym.txt"


class GymRequest(ctypes.Structure):
    """One request of the plant: reset (with an optional seed), step (with an action) or close."""

    _fields_ = [
        ("seq", ctypes.c_uint64),
        ("seed", ctypes.c_uint64),
        ("kind", ctypes.c_uint32),
        ("has_seed", ctypes.c_uint32),
        ("action_len", ctypes.c_uint32),
        ("pad", ctypes.c_uint32),
        ("action", ctypes.c_double * MAX_ACTION),
    ]

    @staticmethod
    def type_name():
        return "pvi::gym::GymRequest/v1"


class GymReply(ctypes.Structure):
    """The answer to the request with the same `seq`: the observation and the env's reward."""

    _fields_ = [
        ("seq", ctypes.c_uint64),
        ("reward", ctypes.c_double),
        ("status", ctypes.c_uint32),
        ("terminated", ctypes.c_uint32),
        ("truncated", ctypes.c_uint32),
        ("obs_len", ctypes.c_uint32),
        ("obs", ctypes.c_double * MAX_OBS),
        ("message_len", ctypes.c_uint32),
        ("pad", ctypes.c_uint32),
        ("message", ctypes.c_uint8 * MAX_MESSAGE),
    ]

    @staticmethod
    def type_name():
        return "pvi::gym::GymReply/v1"


class BridgeError(Exception):
    """A reason the bridge cannot serve, with a kind the Rust side names."""

    def __init__(self, kind, message):
        super().__init__(message)
        self.kind = kind
        self.message = message


def handshake(obj):
    sys.stdout.write(json.dumps(obj) + "\n")
    sys.stdout.flush()


def import_gymnasium():
    try:
        return importlib.import_module("gymnasium")
    except ImportError as e:
        raise BridgeError(
            "missing-package",
            f"the Python package gymnasium is not installed for {sys.executable} ({e}); "
            f"install it with: {INSTALL_LINE}",
        )


def make_env(gym, env_id, kwargs):
    """Makes `env_id`; `module:Id` imports `module` first (it registers `Id`)."""
    if ":" in env_id:
        module, _, name = env_id.partition(":")
        try:
            importlib.import_module(module)
        except ImportError as e:
            raise BridgeError(
                "unknown-env",
                f"plant.gymnasium.env = \"{env_id}\": module {module!r} cannot be imported ({e})",
            )
        env_id = name
    try:
        return gym.make(env_id, **kwargs)
    except gym.error.Error as e:
        raise BridgeError(
            "unknown-env", f"plant.gymnasium.env = \"{env_id}\": {type(e).__name__}: {e}"
        )
    except TypeError as e:
        raise BridgeError(
            "env-error", f"plant.gymnasium.kwargs do not fit \"{env_id}\": {e}"
        )


def box_bounds(space, what):
    """The flat bounds of a `Box` space, or why PVI cannot use the space."""
    from gymnasium import spaces

    if not isinstance(space, spaces.Box):
        hint = (
            "; PVI needs a continuous Box action space (wrap the env to act in a Box)"
            if what == "action"
            else "; PVI needs a flat Box observation"
        )
        kind = "discrete-action" if what == "action" else "bad-observation"
        raise BridgeError(kind, f"the {what} space is {space}{hint}")
    if len(space.shape) != 1:
        raise BridgeError(
            "bad-observation" if what == "observation" else "bad-action",
            f"the {what} space has shape {space.shape}: PVI needs a flat (1-D) Box",
        )
    cap = MAX_OBS if what == "observation" else MAX_ACTION
    if space.shape[0] > cap:
        raise BridgeError(
            "bad-observation" if what == "observation" else "bad-action",
            f"the {what} space has {space.shape[0]} entries, more than the bridge's {cap}",
        )

    def finite_or_none(values):
        # str() of a float32 bound is its shortest decimal (-1.2, not -1.2000000476837158).
        return [float(str(v)) if math.isfinite(float(v)) else None for v in values]

    return {
        "dim": int(space.shape[0]),
        "low": finite_or_none(space.low),
        "high": finite_or_none(space.high),
    }


def describe(env):
    unwrapped = env.unwrapped
    dt = None
    for attr in ("dt", "tau"):
        value = getattr(unwrapped, attr, None)
        if isinstance(value, (int, float)) and value > 0:
            dt = float(value)
            break
    spec = getattr(env, "spec", None)
    return {
        "ok": True,
        "observation": box_bounds(env.observation_space, "observation"),
        "action": box_bounds(env.action_space, "action"),
        "step_seconds": dt,
        "max_episode_steps": getattr(spec, "max_episode_steps", None),
    }


def observation_of(env, obs, initial_state):
    """After a reset: sets the env's `state` to the override and returns its observation."""
    if initial_state is None:
        return obs
    import numpy as np

    unwrapped = env.unwrapped
    if not hasattr(unwrapped, "state"):
        raise BridgeError(
            "env-error",
            "plant.gymnasium.initial_state is set but the environment has no `state` attribute to set",
        )
    current = np.asarray(unwrapped.state)
    if current.shape != (len(initial_state),):
        raise BridgeError(
            "env-error",
            f"plant.gymnasium.initial_state has {len(initial_state)} entries, "
            f"the environment's state has shape {current.shape}",
        )
    unwrapped.state = np.array(initial_state, dtype=current.dtype)
    if hasattr(unwrapped, "_get_obs"):
        return unwrapped._get_obs()
    return np.array(unwrapped.state, dtype=np.float64)


def write_message(reply, text):
    data = text.encode("utf-8", "replace")[:MAX_MESSAGE]
    reply.message_len = len(data)
    ctypes.memmove(reply.message, data, len(data))


def write_obs(reply, obs):
    values = [float(v) for v in list(obs)]
    reply.obs_len = len(values)
    for i, v in enumerate(values):
        reply.obs[i] = v


class Channel:
    """The bridge's ends of the plant's four services."""

    def __init__(self, iox2, base):
        self.iox2 = iox2
        # The plant's processes run without an iceoryx2 config file too: no warning about it.
        iox2.set_log_level(iox2.LogLevel.Error)
        self.node = (
            iox2.NodeBuilder.new()
            .signal_handling_mode(iox2.SignalHandlingMode.Disabled)
            .create(iox2.ServiceType.Ipc)
        )

        def name(suffix):
            return iox2.ServiceName.new(f"{base}/{suffix}")

        self.requests = (
            self.node.service_builder(name("request"))
            .publish_subscribe(GymRequest)
            .open()
            .subscriber_builder()
            .create()
        )
        self.replies = (
            self.node.service_builder(name("reply"))
            .publish_subscribe(GymReply)
            .open()
            .publisher_builder()
            .create()
        )
        self.request_ready = (
            self.node.service_builder(name("request-ready"))
            .event()
            .open()
            .listener_builder()
            .create()
        )
        self.reply_ready = (
            self.node.service_builder(name("reply-ready"))
            .event()
            .open()
            .notifier_builder()
            .create()
        )

    def next_request(self, parent):
        """The next request, or None once the plant process is gone."""
        while True:
            sample = self.requests.receive()
            if sample is not None:
                request = GymRequest.from_buffer_copy(sample.payload().contents)
                sample.delete()
                return request
            if os.getppid() != parent:
                return None
            self.request_ready.timed_wait(self.iox2.Duration.from_millis(200))

    def send(self, reply):
        self.replies.send_copy(reply)
        self.reply_ready.notify()


def serve(env, channel, initial_state, on_end):
    parent = os.getppid()
    terminal_obs = None
    while True:
        request = channel.next_request(parent)
        if request is None or request.kind == REQUEST_CLOSE:
            return
        reply = GymReply()
        reply.seq = request.seq
        try:
            if request.kind == REQUEST_RESET:
                seed = int(request.seed) if request.has_seed else None
                obs, _info = env.reset(seed=seed)
                obs = observation_of(env, obs, initial_state)
                terminal_obs = None
            elif request.kind == REQUEST_STEP:
                if terminal_obs is not None and on_end == "hold":
                    # The episode ended in the environment: its last state is absorbing.
                    obs, reward, terminated, truncated = terminal_obs, 0.0, True, False
                else:
                    import numpy as np

                    n = int(request.action_len)
                    action = np.array(
                        [request.action[i] for i in range(n)],
                        dtype=env.action_space.dtype,
                    )
                    obs, reward, terminated, truncated, _info = env.step(action)
                    if (terminated or truncated) and on_end == "hold":
                        # The episode ended in the env (its goal or its time limit): later
                        # steps repeat its last state until the plant resets.
                        terminal_obs = obs
                reply.reward = float(reward)
                reply.terminated = int(bool(terminated))
                reply.truncated = int(bool(truncated))
            else:
                raise BridgeError("protocol", f"unknown request kind {request.kind}")
            write_obs(reply, obs)
            reply.status = STATUS_OK
        except BridgeError as e:
            reply.status = STATUS_ERROR
            write_message(reply, f"{e.kind}: {e.message}")
        except Exception as e:  # the env raised: say what and where, keep serving
            reply.status = STATUS_ERROR
            where = traceback.extract_tb(e.__traceback__)[-1]
            write_message(
                reply,
                f"env-error: {type(e).__name__}: {e} (at {os.path.basename(where.filename)}:{where.lineno})",
            )
        channel.send(reply)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env", required=True, help="a registered id, or module:Id")
    parser.add_argument("--kwargs", default="{}", help="JSON object for gymnasium.make")
    parser.add_argument("--initial-state", default=None, help="JSON list set as env.unwrapped.state after each reset")
    parser.add_argument(
        "--on-end",
        choices=["hold", "continue"],
        default="hold",
        help="after the env ends its episode: hold its last state, or keep stepping it",
    )
    parser.add_argument("--service", help="base name of the plant's iceoryx2 services")
    parser.add_argument("--describe", action="store_true", help="print the spaces and exit")
    args = parser.parse_args()
    try:
        gym = import_gymnasium()
        try:
            kwargs = json.loads(args.kwargs)
        except json.JSONDecodeError as e:
            raise BridgeError("env-error", f"plant.gymnasium.kwargs is not a JSON object: {e}")
        initial_state = None if args.initial_state is None else json.loads(args.initial_state)
        env = make_env(gym, args.env, kwargs)
        description = describe(env)
        if args.describe:
            handshake(description)
            return 0
        if not args.service:
            raise BridgeError("protocol", "--service is required unless --describe is given")
        try:
            iox2 = importlib.import_module("iceoryx2")
        except ImportError as e:
            raise BridgeError(
                "missing-package",
                f"the Python package iceoryx2 is not installed for {sys.executable} ({e}); "
                f"install it with: {INSTALL_LINE}",
            )
        channel = Channel(iox2, args.service)
    except BridgeError as e:
        handshake({"ok": False, "kind": e.kind, "message": e.message})
        return 2
    except Exception as e:
        handshake({"ok": False, "kind": "env-error", "message": f"{type(e).__name__}: {e}"})
        return 2
    handshake(description)
    serve(env, channel, initial_state, args.on_end)
    env.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
