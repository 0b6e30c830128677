"""TOML mutants of the repository's mission and calibration files, for the fuzz bench: values
replaced by extreme numbers, wrong types, strings; extra, missing and renamed keys; deep nesting;
tables repeated (a formation's vehicles, walls) beyond their counts."""

from __future__ import annotations

import math
import random
import re

_KEY_LINE = re.compile(r"^(\s*)([A-Za-z0-9_\-\"'.]+)(\s*=\s*)(.*)$")
_EDGE_NUMBERS = (
    "0",
    "-0.0",
    "1e-300",
    "-1e-300",
    "5e-324",
    "1e300",
    "-1e300",
    "1.7976931348623157e308",
    "1e309",
    "-1e309",
    "nan",
    "inf",
    "-inf",
    "+inf",
    "123456789",
    "1e6",
    "-1",
    "0.5",
    "1e154",
    str(2**53 + 1),
    str(2**63),
    str(2**64),
    str(10**308),
    str(10**309),
    "0x7fffffffffffffff",
)
_WRONG_TYPES = (
    '"x"',
    '""',
    "true",
    "false",
    "[]",
    "{}",
    "[[]]",
    "1979-05-27T07:32:00Z",
    "07:32:00",
    '"nan"',
    '"inf"',
    '"1.0"',
    "[1, 2]",
    "[1, 2, 3, 4, 5]",
    '["a", "b", "c"]',
    "{ a = 1 }",
    '"a\\nb"',
    '"\\u2028"',
    "[true, false, true]",
)
_EXTRA_KEYS = (
    "period_s",
    "speed_mps",
    "duration_s",
    "laps",
    "radius_m",
    "spread_deg",
    "sigma_axes",
    "sigma_amplitude_mps2",
    "sigma_omega_radps",
    "sigma_noise_max_mps2",
    "sigma_sample_period_s",
    "gust_time_constant_s",
    "max_position_m",
    "hod_form",
    "ancillary_q",
    "ancillary_r",
    "mrpi_max_terms",
    "rate_hz",
    "start_m",
    "zz_unknown",
    "min_separation_m",
    "hold_timeout_s",
    "on_failsafe",
    "offset_m",
    "name",
    '"a\\nb"',
)
_STRINGS = (
    '"takeoff"',
    '"point_to_point"',
    '"circle"',
    '"fan"',
    '"z"',
    '"y"',
    '"ros2"',
    '"gs1"',
    '"client"',
    '"router"',
    '"paper"',
    '"binomial"',
    '"optimize"',
    '"zero"',
    '"stage"',
    '"proportional"',
    '"land"',
    '"hold"',
    '"quad1"',
    '"mocap"',
    '"a.b-c_9"',
    '"' + "q" * 33 + '"',
    '"' + "x" * 10_000 + '"',
    '"\\u0000\\t\\r"',
)


def _number(rng: random.Random, original: str) -> str:
    r = rng.random()
    if r < 0.45:
        return rng.choice(_EDGE_NUMBERS)
    try:
        base = float(original)
    except ValueError:
        base = 1.0
    if not math.isfinite(base) or base == 0.0:
        base = 1.0
    if r < 0.8:
        scaled = base * float(f"1e{rng.randint(-320, 320)}") * rng.choice((1.0, -1.0))
        return repr(scaled) if math.isfinite(scaled) else rng.choice(("inf", "-inf", "nan"))
    if r < 0.9:
        return str(rng.randint(-(10**6), 10**6))
    return repr(base * rng.uniform(-3.0, 3.0))


def _value(rng: random.Random, original: str) -> str:
    """A replacement for a value's text (``original`` guides the kind of replacement)."""
    r = rng.random()
    orig = original.split("#", 1)[0].strip()
    if orig.startswith("[") and r < 0.6:
        inner = [c.strip() for c in orig.strip("[]").split(",") if c.strip()]
        if not inner:
            inner = ["1.0"]
        i = rng.randrange(len(inner))
        roll = rng.random()
        if roll < 0.6:
            inner[i] = _number(rng, inner[i])
        elif roll < 0.75:
            inner.append(_number(rng, "1"))
        elif roll < 0.85:
            inner.pop(i)
        else:
            inner[i] = rng.choice(_WRONG_TYPES)
        return "[" + ", ".join(inner) + "]"
    if r < 0.55:
        return _number(rng, orig)
    if r < 0.75:
        return rng.choice(_WRONG_TYPES)
    if r < 0.85:
        return rng.choice(_STRINGS)
    if r < 0.93:
        d = rng.choice((10, 100, 1000, 5000, 50_000))
        return "[" * d + "]" * d if rng.random() < 0.5 else "{ a = " * d + "1" + " }" * d
    return "9" * rng.choice((20, 309, 400, 4301, 10_000))


def _is_header(line: str) -> bool:
    return line.lstrip().startswith("[")


def _table_copies(lines: list[str], rng: random.Random) -> list[str]:
    """One table (header to the next header) repeated 1 to 12 more times: arrays of tables
    (``[[formation.vehicle]]``, ``[[wall]]``) past their counts; in most copies the names get a
    suffix and the vectors' first component a shift, so that the copies reach the checks beyond
    "names are unique" and "too close"."""
    starts = [i for i, ln in enumerate(lines) if _is_header(ln)]
    i = rng.choice(starts)
    end = next((j for j in starts if j > i), len(lines))
    block = lines[i:end]
    step = rng.choice((0.0, 0.5, 1.5, 1e3))
    copies = [
        _renamed(ln, k, step) if rng.random() < 0.8 else ln
        for k in range(1, rng.choice((1, 2, 8, 9, 12)) + 1)
        for ln in block
    ]
    return lines[:end] + copies + lines[end:]


def _renamed(line: str, k: int, step: float) -> str:
    """Copy ``k`` of a table's line: a string ``name`` suffixed, a vector's first number shifted
    by ``k * step``, anything else as it is."""
    m = _KEY_LINE.match(line)
    if m is None:
        return line
    value = m.group(4).split("#", 1)[0].strip()
    head = f"{m.group(1)}{m.group(2)}{m.group(3)}"
    if m.group(2) == "name" and value.startswith('"'):
        return f'{head}"{value.strip(chr(34))}c{k}"'
    if value.startswith("[") and "," in value:
        first, rest = value[1:].split(",", 1)
        try:
            return f"{head}[{float(first) + k * step!r},{rest}"
        except ValueError:
            return line
    return line


def mutate_toml(text: str, rng: random.Random) -> str:
    """1 to 3 mutations of a TOML file's lines: values replaced (extreme numbers, wrong types,
    deep nesting, huge integers, nan/inf), lines deleted or duplicated, keys renamed or added,
    tables added or repeated, characters inserted."""
    lines = text.splitlines()
    for _ in range(rng.randint(1, 3)):
        if not lines:
            break
        keyed = [
            i
            for i, ln in enumerate(lines)
            if _KEY_LINE.match(ln) and not ln.lstrip().startswith("#")
        ]
        op = rng.random()
        if keyed and op < 0.55:
            i = rng.choice(keyed)
            m = _KEY_LINE.match(lines[i])
            assert m is not None
            lines[i] = f"{m.group(1)}{m.group(2)}{m.group(3)}{_value(rng, m.group(4))}"
        elif keyed and op < 0.65:
            del lines[rng.choice(keyed)]
        elif keyed and op < 0.72:
            i = rng.choice(keyed)
            m = _KEY_LINE.match(lines[i])
            assert m is not None
            lines[i] = f"{m.group(1)}{rng.choice(_EXTRA_KEYS)}{m.group(3)}{m.group(4)}"
        elif op < 0.82:
            i = rng.randrange(len(lines) + 1)
            key = rng.choice(_EXTRA_KEYS)
            lines.insert(i, f"{key} = {_value(rng, rng.choice(('1.0', '[1.0, 2.0, 3.0]')))}")
        elif op < 0.87:
            i = rng.randrange(len(lines))
            lines.insert(i, lines[i])
        elif op < 0.91:
            i = rng.randrange(len(lines) + 1)
            headers = ("[bogus]", "[circle]", "[fan]", "[[x]]", "[mission]", "[", "[formation]")
            lines.insert(i, rng.choice((*headers, "[[formation.vehicle]]", "[[wall]]")))
        elif op < 0.95 and any(_is_header(ln) for ln in lines):
            lines = _table_copies(lines, rng)
        else:
            i = rng.randrange(len(lines))
            ln = lines[i]
            j = rng.randrange(len(ln) + 1)
            lines[i] = (
                ln[:j] + rng.choice(("=", "[", "]", '"', "\\", "\u2028", "\x00", "#", "{")) + ln[j:]
            )
    return "\n".join(lines) + "\n"


_FENCE_LINE = re.compile(r"^(min_m|max_m)\s*=\s*\[[^\]]*\]", re.M)


def formation_layout(text: str, rng: random.Random) -> str:
    """A formation mission (``text`` has ``[[formation.vehicle]]`` tables last) with its vehicles
    replaced by 1 to 12 on a grid of random spacing (0.5 to 1.2 m, around the 0.8 m minimum),
    sometimes a name repeated or a height offset, and half the time a geofence wide enough for
    the grid: formations of other sizes than the file's, accepted and refused."""
    head = text[: text.index("[[formation.vehicle]]")]
    n = rng.choice((1, 2, 2, 3, 4, 5, 6, 8, 9, 10, 10, 11, 12))
    spacing = rng.choice((0.5, 0.79, 0.8, 0.81, 1.0, 1.2))
    cols = rng.randint(1, n)
    rows = -(-n // cols)
    names = [f"v{i}" for i in range(n)]
    if n > 1 and rng.random() < 0.05:
        names[-1] = names[0]
    vehicles = []
    for i, name in enumerate(names):
        x = (i % cols - (cols - 1) / 2) * spacing
        y = (i // cols - (rows - 1) / 2) * spacing
        z = rng.choice((0.0, 0.0, 0.0, 0.3, -0.5))
        vehicles.append(
            f'[[formation.vehicle]]\nname = "{name}"\noffset_m = [{x!r}, {y!r}, {z!r}]\n'
        )
    if rng.random() < 0.5:
        half = (cols * spacing / 2 + 1.0, rows * spacing / 2 + 1.0)
        fence = {
            "min_m": f"[{-half[0]!r}, {-half[1]!r}, 0.0]",
            "max_m": f"[{half[0]!r}, {half[1]!r}, 2.5]",
        }
        head = _FENCE_LINE.sub(lambda m: f"{m.group(1)} = {fence[m.group(1)]}", head)
    return head + "\n".join(vehicles)
