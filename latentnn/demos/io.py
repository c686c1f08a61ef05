"""Demo files: robomimic-style HDF5, written atomically, read with validation.

Layout (one group per trajectory ``o_0, a_0, ..., a_{T-1}, o_T``)::

    data/                         attrs: env_args (JSON), latentnn_env_args (JSON), total,
                                         latentnn_image_size, latentnn_cameras (JSON list),
                                         latentnn_r_done
    data/demo_{i}/                attrs: num_samples = T, latentnn_seed (the reset seed)
        obs/<camera>_image        uint8   [T, H, W, 3]  o_0 .. o_{T-1}, one per camera
        next_obs/<camera>_image   uint8   [T, H, W, 3]  o_1 .. o_T
        actions                   float32 [T, 7]
        rewards                   float32 [T]
        dones                     uint8   [T]   1 on the step that reached the goal
        states                    float64 [T, S] state of o_0 .. o_{T-1} (as robomimic)
        next_states               float64 [T, S] state of o_1 .. o_T

robomimic keeps ``T`` rows of ``states``; we add ``next_states`` (mirroring
``next_obs``) so the final state round-trips. ``latentnn_env_args`` is
``{"env_name": task, "type": "latentnn", "env_kwargs": {...}}``: the env is rebuilt with
``latentnn.envs.make_env(env_name, **env_kwargs)``. ``env_args`` is robomimic's for the
robosuite tasks (env type 1, robosuite's env name and the kwargs our task passes it:
``robosuite_tasks.robomimic_env_args``, including ``seed: 0``, which fixes what robosuite
draws when it builds the model, such as Lift's cube size), so robomimic's env utilities
rebuild the env;
for the other tasks it repeats ``latentnn_env_args`` (files written before
``latentnn_env_args`` existed have only that).

``load_demos`` also reads robomimic datasets made elsewhere: cameras come from
``env_args.env_kwargs.camera_names`` or are inferred (two uint8 ``[T, H, W, 3]``
obs keys, preferring ``*_image``); ``next_obs`` is required (it holds o_T); a
missing ``next_states`` repeats the last state row (``metadata["states_padded"]``).
"""

from __future__ import annotations

import json
import os
import re
import tempfile
from typing import Any

import h5py
import numpy as np

from latentnn.demos.episode import Episode
from latentnn.errors import LatentnnError

IMAGE_SUFFIX = "_image"
ENV_TYPE = "latentnn"
#: robosuite env names (as robomimic files spell them) for our tasks
ROBOSUITE_NAMES = {"lift": "Lift", "door": "Door", "stack": "Stack", "move_can": "PickPlaceCan"}
#: gzip is readable everywhere (lzf is h5py-only); level 4: ~30 ms and 10x smaller per
#: 32-step 64 px PointMaze demo
_IMAGE_COMPRESSION = {"compression": "gzip", "compression_opts": 4}


def check_writable(path: str | os.PathLike, overwrite: bool) -> None:
    """Refuse an existing ``path`` unless ``overwrite``; call it before collecting, so
    a refusal costs no work and leaves the file untouched (``save_demos`` replaces)."""
    path = os.fspath(path)
    if os.path.isdir(path):
        raise LatentnnError(f"{path} is a folder: pass a demo file path to --out")
    if os.path.lexists(path) and not overwrite:
        raise LatentnnError(
            f"{path} already exists: pass --overwrite to replace it, or choose another --out"
        )


def save_demos(
    path: str | os.PathLike,
    episodes: list[Episode],
    *,
    task: str,
    image_size: int,
    camera_names: tuple[str, str],
    env_kwargs: dict | None = None,
) -> None:
    """Write ``episodes`` (each ending in success) to ``path``, atomically.

    ``env_kwargs`` are the ``make_env`` keyword arguments the demos were
    collected with; ``r_done`` among them (default 100) is the success reward.
    """
    path = os.fspath(path)
    env_kwargs = dict(env_kwargs or {})
    if len(camera_names) != 2:
        raise LatentnnError(f"{path}: need exactly two camera names, got {camera_names!r}")
    if not episodes:
        raise LatentnnError(f"{path}: no episodes to save")
    r_done = float(env_kwargs.get("r_done", 100.0))
    for i, ep in enumerate(episodes):
        try:
            ep.validate()
        except ValueError as exc:
            raise LatentnnError(f"{path}: episode {i} is malformed: {exc}") from exc
        if ep.obs.shape[2:] != (image_size, image_size):
            raise LatentnnError(
                f"{path}: episode {i} has {ep.obs.shape[3]}x{ep.obs.shape[2]} images, "
                f"image_size says {image_size}"
            )
        if not ep.success:
            raise LatentnnError(f"{path}: episode {i} does not end in success; demos must")

    directory = os.path.dirname(os.path.abspath(path))
    os.makedirs(directory, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=directory, prefix=f".{os.path.basename(path)}.", suffix=".tmp")
    os.close(fd)
    try:
        with h5py.File(tmp, "w") as f:
            data = f.create_group("data")
            ours = {"env_name": task, "type": ENV_TYPE, "env_kwargs": env_kwargs}
            data.attrs["latentnn_env_args"] = json.dumps(ours)
            data.attrs["env_args"] = json.dumps(_robomimic_env_args(task, image_size) or ours)
            data.attrs["total"] = int(sum(ep.length for ep in episodes))
            data.attrs["latentnn_image_size"] = int(image_size)
            data.attrs["latentnn_cameras"] = json.dumps(list(camera_names))
            data.attrs["latentnn_r_done"] = r_done
            for i, ep in enumerate(episodes):
                _write_episode(data.create_group(f"demo_{i}"), ep, camera_names)
        # flush to disk before the rename, so a crash leaves old file or new, never half
        with open(tmp, "rb+") as fh:
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.remove(tmp)
        raise


def _robomimic_env_args(task: str, image_size: int) -> dict | None:
    if task not in ROBOSUITE_NAMES:
        return None
    from latentnn.envs.robosuite_tasks import robomimic_env_args

    return robomimic_env_args(task, image_size)


def _write_episode(g: h5py.Group, ep: Episode, camera_names: tuple[str, str]) -> None:
    t = ep.length
    g.attrs["num_samples"] = t
    if ep.seed is not None:
        g.attrs["latentnn_seed"] = int(ep.seed)
    hwc = ep.obs.transpose(0, 2, 3, 1)  # [T+1, H, W, 6]
    for key, frames in (("obs", hwc[:-1]), ("next_obs", hwc[1:])):
        grp = g.create_group(key)
        for c, name in enumerate(camera_names):
            grp.create_dataset(
                name + IMAGE_SUFFIX,
                data=np.ascontiguousarray(frames[..., 3 * c : 3 * c + 3]),
                **_IMAGE_COMPRESSION,
            )
    g.create_dataset("actions", data=ep.actions.astype(np.float32))
    g.create_dataset("rewards", data=ep.rewards.astype(np.float32))
    g.create_dataset("dones", data=ep.terminated.astype(np.uint8))
    states = ep.states.astype(np.float64)
    g.create_dataset("states", data=states[:-1])
    g.create_dataset("next_states", data=states[1:])


def load_demos(
    path: str | os.PathLike, *, image_size: int | None = None, task: str | None = None
) -> tuple[list[Episode], dict[str, Any]]:
    """Read all demos in ``path``; every problem is one ``LatentnnError`` line.

    Returns ``(episodes, metadata)``; each episode's ``obs`` is uint8
    ``[T+1, 6, H, W]`` (camera 0 in channels 0-2). ``metadata``: task,
    image_size, camera_names, env_kwargs, num_demos, total_steps, r_done,
    source ("latentnn" or "robomimic"), states_padded.
    ``image_size``/``task``, when given, must match the file.
    """
    path = os.fspath(path)
    if not os.path.exists(path):
        raise LatentnnError(f"demo file {path} does not exist: collect demos first")
    try:
        with h5py.File(path, "r") as f:
            return _read(f, path, image_size, task)
    except OSError as exc:
        # h5py reports truncated, corrupt or non-HDF5 files (and unreadable chunks) as OSError
        raise LatentnnError(
            f"demo file {path} is not a readable HDF5 file (truncated or corrupt?): "
            f"{str(exc).splitlines()[0] if str(exc) else type(exc).__name__}; re-collect it"
        ) from exc


def _json_attr(attrs: h5py.AttributeManager, key: str, path: str) -> Any:
    if key not in attrs:
        return None
    raw = attrs[key]
    if isinstance(raw, bytes):
        raw = raw.decode()
    if not isinstance(raw, str):
        return raw
    try:
        return json.loads(raw)
    except json.JSONDecodeError as exc:
        raise LatentnnError(f"{path}: attribute data.{key} is not valid JSON ({exc})") from exc


def _demo_keys(data: h5py.Group, path: str) -> list[str]:
    keys = [k for k in data if re.fullmatch(r"demo_\d+", k) and isinstance(data[k], h5py.Group)]
    if not keys:
        raise LatentnnError(f"{path}: the data group holds no demo_* groups")
    return sorted(keys, key=lambda k: int(k.split("_")[1]))


def _infer_cameras(demo: h5py.Group, name: str, path: str, env_args: dict | None) -> list[str]:
    """Obs keys of the two cameras, camera 0 first."""
    if "obs" not in demo:
        raise LatentnnError(f"{path}: {name} has no 'obs' group")
    obs = demo["obs"]
    named = ((env_args or {}).get("env_kwargs") or {}).get("camera_names")
    if isinstance(named, list):
        keys = [c + IMAGE_SUFFIX for c in named if c + IMAGE_SUFFIX in obs]
        if len(keys) >= 2:
            return keys[:2]
    images = sorted(
        k
        for k, v in obs.items()
        if isinstance(v, h5py.Dataset) and v.dtype == np.uint8 and v.ndim == 4 and v.shape[-1] == 3
    )
    preferred = [k for k in images if k.endswith(IMAGE_SUFFIX)]
    keys = preferred if len(preferred) >= 2 else images
    if len(keys) < 2:
        raise LatentnnError(
            f"{path}: {name}/obs has {len(images)} uint8 [T, H, W, 3] image key(s) "
            f"({', '.join(images) or 'none'}); latentnn needs two cameras"
        )
    # robomimic's wrist camera goes second (camera 1), whatever its name sorts as
    wrist = [k for k in keys if "eye_in_hand" in k or "wrist" in k]
    if wrist and len(keys) > len(wrist):
        return [next(k for k in keys if k not in wrist), wrist[0]]
    return keys[:2]


def _read(
    f: h5py.File, path: str, image_size: int | None, task: str | None
) -> tuple[list[Episode], dict[str, Any]]:
    if "data" not in f or not isinstance(f["data"], h5py.Group):
        raise LatentnnError(f"{path}: no 'data' group; not a robomimic-style demo file")
    data = f["data"]
    keys = _demo_keys(data, path)
    ours = "latentnn_cameras" in data.attrs
    key = "latentnn_env_args" if "latentnn_env_args" in data.attrs else "env_args"
    env_args = _json_attr(data.attrs, key, path)
    env_args = env_args if isinstance(env_args, dict) else None
    file_task = env_args.get("env_name") if env_args else None
    if task is not None and file_task is not None and not _same_task(task, file_task):
        raise LatentnnError(
            f"{path}: demos are for task {file_task!r}, not {task!r}: "
            "pass the matching --task or collect demos for this task"
        )
    if ours:
        cams = _json_attr(data.attrs, "latentnn_cameras", path)
        obs_keys = [c + IMAGE_SUFFIX for c in cams]
        r_done = float(data.attrs.get("latentnn_r_done", 100.0))
    else:
        obs_keys = _infer_cameras(data[keys[0]], keys[0], path, env_args)
        r_done = None  # robomimic rewards are 0/1 from another task definition
    cam_names = tuple(k[: -len(IMAGE_SUFFIX)] if k.endswith(IMAGE_SUFFIX) else k for k in obs_keys)

    episodes, padded, size = [], False, None
    for name in keys:
        ep, ep_padded = _read_episode(data[name], name, path, obs_keys, r_done, ours)
        padded |= ep_padded
        h, w = ep.obs.shape[2:]
        if h != w:
            raise LatentnnError(f"{path}: {name} has non-square {w}x{h} images; need square")
        if size is None:
            size = h
        elif h != size:
            raise LatentnnError(f"{path}: {name} has {h} px images but demo_0 has {size} px")
        episodes.append(ep)
    if ours and int(data.attrs["latentnn_image_size"]) != size:
        raise LatentnnError(
            f"{path}: images are {size} px but data.attrs latentnn_image_size says "
            f"{int(data.attrs['latentnn_image_size'])}"
        )
    if image_size is not None and size != image_size:
        raise LatentnnError(
            f"{path}: demos have {size}x{size} images but image size {image_size} was "
            f"requested: pass --image-size {size} or re-collect demos at {image_size} px"
        )
    total = sum(ep.length for ep in episodes)
    if "total" in data.attrs and int(data.attrs["total"]) != total:
        raise LatentnnError(
            f"{path}: data.attrs total says {int(data.attrs['total'])} steps "
            f"but the demos hold {total}"
        )
    meta = {
        "task": file_task,
        "image_size": size,
        "camera_names": cam_names,
        "env_kwargs": dict((env_args or {}).get("env_kwargs") or {}),
        "num_demos": len(episodes),
        "total_steps": total,
        "r_done": r_done,
        "source": ENV_TYPE if ours else "robomimic",
        "states_padded": padded,
    }
    return episodes, meta


def _same_task(task: str, file_task: str) -> bool:
    names = {task.lower(), ROBOSUITE_NAMES.get(task, task).lower()}
    return str(file_task).lower() in names


def _get(g: h5py.Group, key: str, name: str, path: str, hint: str = "") -> np.ndarray:
    if key not in g or not isinstance(g[key], h5py.Dataset):
        raise LatentnnError(f"{path}: {name} is missing '{key}'{hint}")
    return g[key][()]


def _read_episode(
    g: h5py.Group, name: str, path: str, obs_keys: list[str], r_done: float | None, ours: bool
) -> tuple[Episode, bool]:
    """One demo group -> (Episode, whether the final state row was padded)."""
    if "next_obs" not in g:
        raise LatentnnError(
            f"{path}: {name} has no 'next_obs' group, so its final frame o_T is unknown; "
            "re-export the dataset with next_obs"
        )
    actions = _get(g, "actions", name, path)
    t = actions.shape[0] if actions.ndim == 2 else -1
    if actions.ndim != 2 or actions.shape[1] != 7:
        raise LatentnnError(f"{path}: {name}/actions has shape {actions.shape}, need [T, 7]")
    if t == 0:
        raise LatentnnError(f"{path}: {name} is empty (0 steps)")
    arrays = {k: _get(g, k, name, path) for k in ("rewards", "dones")}
    has_states = "states" in g
    states = _get(g, "states", name, path) if has_states else np.zeros((t, 0))
    states = states.reshape(states.shape[0], -1)
    frames: dict[str, list[np.ndarray]] = {"obs": [], "next_obs": []}
    for grp in frames:
        if grp not in g or not isinstance(g[grp], h5py.Group):
            raise LatentnnError(f"{path}: {name} has no '{grp}' group")
        for key in obs_keys:
            img = _get(g[grp], key, f"{name}/{grp}", path)
            if img.dtype != np.uint8 or img.ndim != 4 or img.shape[-1] != 3:
                raise LatentnnError(
                    f"{path}: {name}/{grp}/{key} is {img.dtype}{list(img.shape)}, "
                    "need uint8 [T, H, W, 3]"
                )
            frames[grp].append(img)
    lengths = {"actions": t, "rewards": len(arrays["rewards"]), "dones": len(arrays["dones"])}
    lengths["states"] = states.shape[0]
    for grp, imgs in frames.items():
        for key, img in zip(obs_keys, imgs, strict=True):
            lengths[f"{grp}/{key}"] = img.shape[0]
    if "num_samples" in g.attrs:
        lengths["attrs num_samples"] = int(g.attrs["num_samples"])
    if len(set(lengths.values())) != 1:
        listing = ", ".join(f"{k} {v}" for k, v in lengths.items())
        raise LatentnnError(f"{path}: {name} has inconsistent lengths ({listing})")
    shapes = {img.shape[1:] for imgs in frames.values() for img in imgs}
    if len(shapes) != 1:
        raise LatentnnError(f"{path}: {name} cameras differ in image shape {sorted(shapes)}")
    rewards = arrays["rewards"].astype(np.float32).reshape(t)
    dones = arrays["dones"].reshape(t)
    if not dones[-1]:
        raise LatentnnError(
            f"{path}: {name} does not end in success (last dones is {dones[-1]}); "
            "demos must reach the goal"
        )
    if r_done is not None and rewards[-1] != r_done:
        raise LatentnnError(
            f"{path}: {name} does not end in success (last reward {rewards[-1]:g}, "
            f"success reward is {r_done:g})"
        )
    if "next_states" in g:
        next_states = _get(g, "next_states", name, path).reshape(t, -1)
        states = np.concatenate([states, next_states[-1:]], axis=0)
        padded = False
    else:
        states = np.concatenate([states, states[-1:]], axis=0)
        padded = has_states
    cur = np.concatenate(frames["obs"], axis=-1)  # [T, H, W, 6]
    nxt = np.concatenate(frames["next_obs"], axis=-1)
    if ours and not np.array_equal(cur[1:], nxt[:-1]):
        # our files store each frame twice; disagreement means a damaged file
        # (not checked on others' files, whose renders may differ by a few bits)
        raise LatentnnError(f"{path}: {name} next_obs[t] differs from obs[t+1]")
    obs = np.concatenate([cur, nxt[-1:]], axis=0)  # [T+1, H, W, 6]
    ep = Episode(
        obs=np.ascontiguousarray(obs.transpose(0, 3, 1, 2)),
        actions=actions.astype(np.float32),
        rewards=rewards,
        terminated=dones.astype(bool),
        states=states.astype(np.float64),
        seed=int(g.attrs["latentnn_seed"]) if "latentnn_seed" in g.attrs else None,
    )
    return ep, padded
