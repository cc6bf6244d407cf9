"""The learner's checkpoint in the run folder, in the Rust learner's format
(`services/learner/src/checkpoint.rs`): written atomically (temporary file, fsync, rename);
one that cannot be used is moved aside, never overwritten."""

import math
import os
import time
import tomllib

import tomli_w

from . import payloads as p

FORMAT = "phototaxis-learner-checkpoint/1"


def path(run_dir):
    return os.path.join(run_dir, "state", "learner.checkpoint.toml")


def table(state):
    """A `LearnerState` as the TOML table the Rust learner writes."""
    out = {}
    for name, _ in p.LearnerState._fields_:
        value = getattr(state, name)
        out[name] = list(value) if hasattr(value, "__len__") else value
    return out


def state_from_table(table, where):
    """A `LearnerState` from its TOML table (a checkpoint's, a resume file, a fresh state);
    a ValueError names the field missing from `where`."""
    state = p.LearnerState()
    for name, _ in p.LearnerState._fields_:
        if name not in table:
            raise ValueError(f"{where}: field `{name}` is missing")
        value = table[name]
        if isinstance(value, list):
            getattr(state, name)[:] = value
        else:
            setattr(state, name, value)
    return state


def save(file, robot, state):
    os.makedirs(os.path.dirname(file), exist_ok=True)
    text = tomli_w.dumps({"format": FORMAT, "robot": robot, "state": table(state)})
    tmp = file + ".tmp"
    with open(tmp, "w", encoding="utf-8") as f:
        f.write(text)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, file)


def load(file, robot):
    """The state of `robot`'s checkpoint; None when there is none. A ValueError names the
    file and what is wrong."""
    if not os.path.exists(file):
        return None
    try:
        with open(file, "rb") as f:
            doc = tomllib.load(f)
    except (OSError, tomllib.TOMLDecodeError) as e:
        raise ValueError(f"checkpoint {file}: {e}") from e
    if doc.get("format") != FORMAT:
        raise ValueError(f"checkpoint {file}: format {doc.get('format')!r}, this learner "
                         f"reads {FORMAT!r}")
    if doc.get("robot") != robot:
        raise ValueError(f"checkpoint {file}: belongs to robot {doc.get('robot')!r}, "
                         f"not {robot!r}")
    try:
        state = state_from_table(doc["state"], f"checkpoint {file}: state")
    except (KeyError, TypeError, ValueError, OverflowError) as e:
        raise ValueError(f"checkpoint {file}: {e}") from e
    bad = [i for i, w in enumerate(state.weights) if not math.isfinite(w)]
    if bad:
        raise ValueError(f"checkpoint {file}: weights[{bad[0]}] = {state.weights[bad[0]]} "
                         "is not finite")
    return state


def set_aside(file, why):
    """Moves `file` aside as `<name>.<why>-<unix ms>.toml`; returns the new path."""
    stem = os.path.splitext(file)[0]
    ms = int(time.time() * 1000)
    for n in range(1000):
        aside = f"{stem}.{why}-{ms}.toml" if n == 0 else f"{stem}.{why}-{ms}-{n}.toml"
        if not os.path.exists(aside):
            os.rename(file, aside)
            return aside
    raise OSError(f"cannot find a free name to set {file} aside")
