"""``pipeline.toml``: profiles of stage parameters, presets, and ``-s stage.key=value``.

Precedence, lowest first: the ``Params`` defaults, ``[profiles.<name>.<stage>]``, then
``-s`` overrides. A preset (``[presets."train.method".tn100-bc]``) is a bundle of other
keys that a value switches on, sitting just below whoever chose the value (see ``_presets``). A comma list in ``-s``
(``-s train.method=bc,tn100-bc``) is a sweep: one variant per value (cartesian product
over several swept keys); variants share every artifact whose key they have in common.
"""

from __future__ import annotations

import dataclasses
import inspect
import itertools
import math
import re
import types
import typing
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from tubenerf_flow.flow.graph import FieldInfo, StageSpec


class ConfigError(Exception):
    """Bad configuration: names the file or flag, the key, the value and what is allowed."""


@dataclass(frozen=True)
class Variant:
    label: str                      # "" for a run without a sweep, else "train.method=bc"
    params: dict[str, Any]          # stage name -> Params instance
    raw: dict[str, dict[str, Any]]  # stage name -> {key: value} as configured


@dataclass(frozen=True)
class PipelineConfig:
    path: Path
    data: dict
    lines: dict = dataclasses.field(default_factory=dict)
    """(table path…, key) -> line number in the file, for messages (see ``_locate``)."""
    cache_path: Path | None = None
    """Where :meth:`save_cache` writes the parsed file (None: the cache is current, or there is none)."""
    cache_entry: dict | None = None

    def save_cache(self) -> None:
        """Write the parsed file to the store's cache, so that the next no-op imports no TOML parser.
        Call it only on a checked, writable store (``Pipeline.save_caches``)."""
        import json

        from tubenerf_flow.flow.store import write_cache_text

        if self.cache_path is None or self.cache_entry is None or not self.cache_path.parent.is_dir():
            return
        try:
            text = json.dumps(self.cache_entry)
        except (TypeError, ValueError):  # TOML dates are not JSON: no cache
            return
        write_cache_text(self.cache_path, text)

    def where(self, *path: str, key: str | None = None) -> str:
        """``pipeline.toml:12 [profiles.tiny.nerf] steps``: the file, the line of the longest
        known prefix of ``path`` (and ``key``), the table and the key."""
        full = path + ((key,) if key else ())
        line = next((self.lines[full[:i]] for i in range(len(full), 0, -1) if full[:i] in self.lines), None)
        table = ".".join(f'"{p}"' if "." in p else p for p in path)
        return f"{self.path.name}{f':{line}' if line else ''} [{table}]" + (f" {key}" if key else "")

    @property
    def profiles(self) -> list[str]:
        return sorted(self.data.get("profiles", {}))

    @property
    def default_profile(self) -> str:
        return self.data.get("default_profile", "quick")

    def section(self, name: str) -> dict:
        return self.data.get(name, {})


TOP_KEYS = ("default_profile", "profiles", "presets", "executor")
_PROFILE_NAME = re.compile(r"[A-Za-z0-9_-][A-Za-z0-9_.-]*")
MAX_VARIANTS = 1000
"""Most variants one sweep (``-s`` comma lists, their product) may make."""
EXECUTOR_KINDS = ("local", "serial", "ray")
EXECUTOR_KEYS = ("kind", "workers", "start", "address", "resources")
POOL_STARTS = ("forkserver", "spawn")


def load_config(path: Path, cache: Path | None = None) -> PipelineConfig:
    """Read ``pipeline.toml`` (absent: an empty config). Its encoding, syntax and top-level keys
    are checked here; :func:`check_config` checks the rest against the stages. With ``cache`` (a
    JSON file in the store), an unchanged file is read back from there: a no-op run imports no
    TOML parser."""
    if _check_config_path(path) is None:
        return PipelineConfig(path, {})
    data, lines, entry = _read_toml(path, cache)
    config = PipelineConfig(path, data, lines, cache if entry is not None else None, entry)
    for k in data:
        if k not in TOP_KEYS:
            raise ConfigError(f"{config.where(k)}: unknown top-level key `{k}`{_nearest(k, TOP_KEYS)}; "
                              f"allowed: {', '.join(TOP_KEYS)}")
    return config


def _check_config_path(path: Path) -> str | None:
    """``"file"``, or None where nothing is there; a folder, a FIFO, a link loop or a link to nothing is
    refused (never read as "no profiles", never opened to block on)."""
    from tubenerf_flow.flow.paths import entry_kind

    kind = entry_kind(str(path))
    if kind not in ("file", None):
        raise ConfigError(f"{path}: {'a folder' if kind == 'folder' else kind}, not a TOML file; "
                          "make it the config file, or move it away")
    return kind


def _read_toml(path: Path, cache: Path | None) -> tuple[dict, dict, dict | None]:
    """The parsed file, its line locator and, on a cache miss, the cache entry to save: from
    ``cache`` when it holds the same bytes (their sha256; reading a few kB costs far less than
    importing a TOML parser). Nothing is written here: the store is not yet checked
    (:meth:`PipelineConfig.save_cache` writes it once it is)."""
    import hashlib
    import json

    try:
        raw = path.read_bytes()
    except OSError as e:
        raise ConfigError(f"{path}: cannot read it ({e.strerror}); fix its permissions") from None
    sig = hashlib.sha256(raw).hexdigest()
    try:
        hit = json.loads(cache.read_text()) if cache is not None else None
    except (OSError, ValueError):
        hit = None
    if isinstance(hit, dict) and hit.get("sig") == sig and isinstance(hit.get("lines"), list):
        return hit["data"], {tuple(k): v for k, v in hit["lines"]}, None
    import tomllib

    try:
        text = raw.decode("utf-8").removeprefix("\ufeff")
    except UnicodeDecodeError as e:
        line = raw[:e.start].count(b"\n") + 1
        raise ConfigError(f"{path.name}:{line}: not UTF-8 text (byte 0x{raw[e.start]:02x}); save the file as UTF-8") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        m = re.search(r"at line (\d+)", str(e))
        raise ConfigError(f"{path.name}{':' + m.group(1) if m else ''}: not valid TOML ({e}); fix that line") from None
    lines = _locate(text)
    return data, lines, {"sig": sig, "data": data, "lines": [[list(k), v] for k, v in lines.items()]}


_HEADER = re.compile(r"^\s*\[\[?\s*([^\[\]]+?)\s*\]\]?\s*(#.*)?$")
_KEY = re.compile(r"""^\s*((?:"[^"]*"|'[^']*'|[A-Za-z0-9_-]+)(?:\s*\.\s*(?:"[^"]*"|'[^']*'|[A-Za-z0-9_-]+))*)\s*=""")


def _locate(text: str) -> dict[tuple, int]:
    """Line numbers of the tables and keys of a TOML text, by table path: tomllib keeps none."""
    lines: dict[tuple, int] = {}
    table: tuple = ()
    for i, line in enumerate(text.splitlines(), 1):
        if m := _HEADER.match(line):
            table = _dotted(m.group(1))
            path = table
        elif m := _KEY.match(line):
            path = table + _dotted(m.group(1))
        else:
            continue
        for n in range(1, len(path) + 1):  # a table's line is where it or its first part appears
            lines.setdefault(path[:n], i)
    return lines


def _dotted(s: str) -> tuple:
    import tomllib

    try:  # let TOML itself split a dotted key with quoted parts
        d, path = tomllib.loads(f"{s} = 0"), []
    except tomllib.TOMLDecodeError:
        return (s,)
    while isinstance(d, dict) and len(d) == 1:
        k = next(iter(d))
        path.append(k)
        d = d[k]
    return tuple(path)


def check_config(config: PipelineConfig, specs: dict[str, StageSpec]) -> None:
    """Check the whole of ``pipeline.toml`` against the stages before anything runs: sections,
    every profile's values (types and ranges), preset selectors, options and bundles, and
    ``[executor]``. Raises :class:`ConfigError` naming the file, the line, the key and the fix."""
    data = config.data
    _check_executor(config, data.get("executor", {}))
    profiles = data.get("profiles", {})
    if not isinstance(profiles, dict):
        raise ConfigError(f"{config.where('profiles')}: expected tables [profiles.<name>.<stage>], got {profiles!r}")
    default = data.get("default_profile", "quick")
    for name in [*profiles, *([default] if isinstance(default, str) else [])]:
        if not _PROFILE_NAME.fullmatch(name):  # a profile names folders in the store (refs/<profile>/)
            raise ConfigError(f"{config.where('profiles', name) if name in profiles else config.where('default_profile')}: "
                              f"profile name {name!r}: use letters, digits, '_', '-' and '.', not first")
    if not isinstance(default, str) or (profiles and default not in profiles):
        raise ConfigError(f"{config.where('default_profile')}: default_profile = {default!r} names no "
                          f"[profiles.<name>]; profiles: {', '.join(sorted(profiles)) or '(none)'}")
    resolver = Resolver(specs, config, checked=True)
    for name, stages in profiles.items():
        if not isinstance(stages, dict):
            raise ConfigError(f"{config.where('profiles', name)}: expected a table of stages, got {stages!r}")
        resolver._instantiate(resolver.profile_values(name), lambda stage, n=name: config.where("profiles", n, stage))
    presets = data.get("presets", {})
    if not isinstance(presets, dict):
        raise ConfigError(f"{config.where('presets')}: expected tables [presets.\"stage.key\".<value>], got {presets!r}")
    for selector, options in presets.items():
        _check_preset(config, resolver, selector, options)


def _check_executor(config: PipelineConfig, ex: Any) -> None:
    if not isinstance(ex, dict):
        raise ConfigError(f"{config.where('executor')}: expected a table with kind = \"local\", got {ex!r}")
    for k, v in ex.items():
        where = config.where("executor", key=k)
        if k not in EXECUTOR_KEYS:
            raise ConfigError(f"{where}: unknown key{_nearest(k, EXECUTOR_KEYS)}; keys: {', '.join(EXECUTOR_KEYS)}")
        if k == "kind" and v not in EXECUTOR_KINDS:
            raise ConfigError(f"{where} = {v!r}: allowed values are {', '.join(EXECUTOR_KINDS)}{_nearest(str(v), EXECUTOR_KINDS)}")
        if k == "workers" and (type(v) is not int or v < 1):
            raise ConfigError(f"{where} = {v!r}: expected an int >= 1 (processes of the fan-out)")
        if k == "start" and v not in POOL_STARTS:
            raise ConfigError(f"{where} = {v!r}: allowed values are {', '.join(POOL_STARTS)} (how the local pool's "
                              f"workers start){_nearest(str(v), POOL_STARTS)}")
        if k == "address" and not isinstance(v, str):
            raise ConfigError(f"{where} = {v!r}: expected a string such as \"auto\" or \"HEAD:6379\"")
        if k == "resources" and not (isinstance(v, dict) and all(
                isinstance(n, (int, float)) and not isinstance(n, bool) and n >= 0 for n in v.values())):
            raise ConfigError(f"{where} = {v!r}: expected a table of Ray resources each stage task asks for, "
                              "such as {CPU = 2, build = 1} (numbers >= 0)")


def _check_preset(config: PipelineConfig, resolver: "Resolver", selector: str, options: Any) -> None:
    where = config.where("presets", selector)
    if selector.count(".") < 1 or not all(selector.split(".", 1)):
        raise ConfigError(f"{where}: a preset selector is stage.key, quoted: [presets.\"train.method\".<value>]")
    stage, key = selector.split(".", 1)
    f = resolver._field(stage, key, where)
    if not isinstance(options, dict):
        raise ConfigError(f"{where}: expected one table per value of {selector}, got {options!r}")
    for option, bundle in options.items():
        w = config.where("presets", selector, option)
        coerce(option, f.type, f"{w}: the value {selector}")
        if not isinstance(bundle, dict):
            raise ConfigError(f"{w}: a preset bundle is a table of stage = {{ key = value }}, got {bundle!r}")
        for target, table in bundle.items():
            wt = config.where("presets", selector, option, target)
            if not isinstance(table, dict):
                raise ConfigError(f"{wt}: expected {target} = {{ key = value }}, got {table!r}")
            for k, v in table.items():
                tf = resolver._field(target, k, wt)
                coerce(v, tf.type, config.where("presets", selector, option, target, key=k))


def _nearest(word: str, choices) -> str:
    import difflib

    m = difflib.get_close_matches(word, list(choices), n=1, cutoff=0.6)
    return f" (did you mean `{m[0]}`?)" if m else ""


def _type_name(t: Any) -> str:
    origin = typing.get_origin(t)
    if origin is typing.Literal:
        return "one of " + ", ".join(repr(a) for a in typing.get_args(t))
    if origin is tuple:
        return f"a list of {_type_name(typing.get_args(t)[0])}"
    return getattr(t, "__name__", str(t))


def coerce(value: Any, t: Any, where: str) -> Any:
    """Check (TOML values) or parse (``-s`` strings) ``value`` as type ``t``."""
    origin = typing.get_origin(t)
    if origin is typing.Union or origin is types.UnionType:  # Optional[int], int | None
        args = [a for a in typing.get_args(t) if a is not type(None)]
        if value is None or (isinstance(value, str) and value.lower() in ("none", "null", "")):
            return None
        return coerce(value, args[0], where)
    if origin is typing.Literal:
        allowed = typing.get_args(t)
        if value not in allowed:
            raise ConfigError(f"{where} = {value!r}: allowed values are {', '.join(map(str, allowed))}{_nearest(str(value), map(str, allowed))}")
        return value
    if origin is tuple:
        inner = typing.get_args(t)[0]
        if isinstance(value, str):
            s = value.strip()
            if not (s.startswith("[") and s.endswith("]")):
                raise ConfigError(f"{where} = {value!r}: expected a list like [1, 2]")
            parts = [p for p in s[1:-1].split(",") if p.strip()]
            value = [p.strip().strip("\"'") for p in parts]
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{where} = {value!r}: expected {_type_name(t)}")
        return tuple(coerce(v, inner, where) for v in value)
    try:
        if t is bool:
            if isinstance(value, bool):
                return value
            if isinstance(value, str) and value.lower() in ("true", "1", "yes", "on", "false", "0", "no", "off"):
                return value.lower() in ("true", "1", "yes", "on")
            raise ValueError
        if t is int:
            if isinstance(value, bool) or (isinstance(value, float) and not value.is_integer()):
                raise ValueError
            return int(value)
        if t is float:
            if isinstance(value, bool) or not math.isfinite(float(value)):
                raise ValueError
            return float(value)
        if isinstance(t, type) and issubclass(t, str):
            if not isinstance(value, str):
                raise ValueError
            return t(value)
    except (TypeError, ValueError):
        raise ConfigError(f"{where} = {value!r}: expected {_type_name(t)}") from None
    raise ConfigError(f"{where}: unsupported parameter type {t}")


def _split_top(s: str) -> list[str]:
    """Split on commas outside brackets: ``a,[1,2],b`` -> ['a', '[1,2]', 'b']."""
    parts, depth, cur = [], 0, ""
    for ch in s:
        depth += ch == "["
        depth -= ch == "]"
        if ch == "," and depth == 0:
            parts.append(cur)
            cur = ""
        else:
            cur += ch
    parts.append(cur)
    return [p.strip() for p in parts]


def parse_overrides(items: list[str]) -> list[tuple[str, str, list[str]]]:
    """``-s stage.key=v1,v2`` -> [(stage, key, [v1, v2])]."""
    out = []
    for item in items:
        if "=" not in item or "." not in item.split("=", 1)[0]:
            raise ConfigError(f"-s {item!r}: expected stage.key=value, e.g. -s render.n_samples=50")
        lhs, rhs = item.split("=", 1)
        stage, key = lhs.strip().split(".", 1)
        twice = next((o for o in out if o[:2] == (stage, key)), None)
        if twice is not None:  # the last would silently win, or a sweep be cut to one value
            raise ConfigError(f"-s {stage}.{key} is given twice ({','.join(twice[2])} and {rhs}); give it once "
                              "(a comma list makes a sweep: -s stage.key=v1,v2)")
        out.append((stage, key, _split_top(rhs)))
    return out


class Resolver:
    """Turns a profile plus overrides into checked ``Params`` for every stage."""

    def __init__(self, specs: dict[str, StageSpec], config: PipelineConfig, checked: bool = False):
        self.specs, self.config = specs, config
        if not checked:
            check_config(config, specs)

    def _field(self, stage: str, key: str, where: str) -> FieldInfo:
        if stage not in self.specs:
            raise ConfigError(f"{where}: unknown stage `{stage}`{_nearest(stage, self.specs)}; stages: {', '.join(self.specs)}")
        fields = {f.name: f for f in self.specs[stage].fields}
        if key not in fields:
            allowed = ", ".join(fields) or "(this stage has no parameters)"
            raise ConfigError(f"{where}: unknown key `{stage}.{key}`{_nearest(key, fields)}; keys of {stage}: {allowed}")
        return fields[key]

    def profile_values(self, profile: str) -> dict[str, dict[str, Any]]:
        profiles = self.config.section("profiles")
        if not profiles and profile != self.config.default_profile:
            raise ConfigError(f"--profile {profile!r}: there are no profiles in {self.config.path} (no "
                              f"[profiles.<name>.<stage>] tables), so only the default, {self.config.default_profile!r}, "
                              f"runs (with the stages' defaults); add [profiles.{profile}.<stage>] there, or leave "
                              "--profile out")
        if profiles and profile not in profiles:
            raise ConfigError(f"--profile {profile!r}: no [profiles.{profile}] in {self.config.path}; profiles: "
                              f"{', '.join(sorted(profiles))}{_nearest(profile, profiles)}")
        values: dict[str, dict[str, Any]] = {}
        for stage, table in profiles.get(profile, {}).items():
            where_t = self.config.where("profiles", profile, stage)
            if not isinstance(table, dict):
                raise ConfigError(f"{where_t}: expected a table of keys, got {table!r}")
            for key, val in table.items():
                where_k = self.config.where("profiles", profile, stage, key=key)
                f = self._field(stage, key, where_k)
                values.setdefault(stage, {})[key] = coerce(val, f.type, where_k)
        return values

    def _presets(self, values: dict[str, dict[str, Any]], profile_keys: set, cli_keys: set) -> None:
        """Switch on the bundle of each preset selector's current value. A bundle sits just below
        the source that chose the value: a value from the defaults or the profile does not override
        the profile's own keys; a value from ``-s`` overrides the profile but not other ``-s`` keys."""
        for selector, options in self.config.section("presets").items():
            stage, key = selector.split(".", 1)
            f = self._field(stage, key, f"{self.config.path.name} [presets.\"{selector}\"]")
            current = values.get(stage, {}).get(key, f.default)
            bundle = options.get(str(current))
            if bundle is None:
                continue
            protected = cli_keys if (stage, key) in cli_keys else cli_keys | profile_keys
            for target, table in bundle.items():
                for k, v in table.items():
                    where = self.config.where("presets", selector, str(current), target, key=k)
                    tf = self._field(target, k, where)
                    if (target, k) not in protected:
                        values.setdefault(target, {})[k] = coerce(v, tf.type, where)

    def variants(self, profile: str, overrides: list[str]) -> list[Variant]:
        base = self.profile_values(profile)
        parsed = parse_overrides(overrides)
        axes = []
        for stage, key, vals in parsed:
            f = self._field(stage, key, f"-s {stage}.{key}")
            axes.append([(stage, key, coerce(v, f.type, f"-s {stage}.{key}")) for v in vals])
        swept = [a for a in axes if len(a) > 1]
        n = math.prod(len(a) for a in swept)
        if n > MAX_VARIANTS:  # planning them all would take minutes and fill the store's refs
            raise ConfigError(f"-s: a sweep of {n:,} variants ({' x '.join(f'{a[0][0]}.{a[0][1]} {len(a)}' for a in swept)}); "
                              f"at most {MAX_VARIANTS:,} in one run: split it into smaller sweeps")
        out = []
        for combo in itertools.product(*axes) if axes else [()]:
            values = {s: dict(kv) for s, kv in base.items()}
            for stage, key, v in combo:
                values.setdefault(stage, {})[key] = v
            self._presets(values, {(s, k) for s, kv in base.items() for k in kv}, {(s, k) for s, k, _ in combo})
            label = " ".join(f"{s}.{k}={v}" for (s, k, v) in combo if any(a[0][:2] == (s, k) for a in swept))
            params = self._derive(values, self._instantiate(values))
            self._cross_check(params)
            out.append(Variant(label, params, values))
        return out

    def _derive(self, values: dict[str, dict[str, Any]], params: dict[str, Any]) -> dict[str, Any]:
        """Each stage's ``derive(params)``: the keys of other stages that its Params fix take the
        derived value (into ``values`` too); one set to another value (profile, preset or ``-s``) is refused."""
        derived: dict[str, dict[str, Any]] = {}
        for name, spec in self.specs.items():
            for target, kv in (spec.derive(params[name]) if spec.derive else {}).items():
                for k, v in kv.items():
                    self._field(target, k, f"stages/{name}.py derive()")
                    if getattr(params[target], k) != v and k in values.get(target, {}):
                        why = (inspect.getdoc(spec.derive) or "").split("\n")[0]
                        raise ConfigError(f"{target}.{k} = {values[target][k]!r} is set (by -s, the profile or a preset), "
                                          f"but {name}'s settings make it {v!r} ({name}: {why}): leave {target}.{k} unset")
                    derived.setdefault(target, {})[k] = v
        for target, kv in derived.items():
            values.setdefault(target, {}).update(kv)
        return self._instantiate(values) if derived else params

    def _cross_check(self, params: dict[str, Any]) -> None:
        """Each stage's ``check(params)``: its Params against the other stages' (after presets)."""
        for name, spec in self.specs.items():
            if spec.check is not None:
                try:
                    spec.check(params)
                except ValueError as e:
                    raise ConfigError(f"{self.config.path.name}: {name}: {e}") from None

    def _instantiate(self, values: dict[str, dict[str, Any]], where=None) -> dict[str, Any]:
        """Every stage's Params from ``values``; a refused value names ``where(stage)`` (the
        profile's table) and the keys set."""
        params = {}
        for name, spec in self.specs.items():
            kv = values.get(name, {})
            ranges = {f.name: f.range for f in spec.fields if f.range is not None}
            try:
                refused = next((m for k, v in kv.items() if k in ranges and (m := ranges[k].refusal(k, v))), None)
                if refused:  # the declared range first: its message names the key and the range
                    raise ValueError(refused)
                params[name] = spec.params_cls(**kv)
            except (ValueError, TypeError) as e:
                keys = ", ".join(f"{name}.{k}={v!r}" for k, v in kv.items()) or "defaults"
                raise ConfigError(f"{where(name) + ': ' if where else ''}{name} ({keys}): {e}") from None
        return params


def params_dict(p: Any) -> dict[str, Any]:
    """A Params instance as plain JSON-able values (tuples become lists)."""
    return {k: list(v) if isinstance(v, tuple) else v for k, v in dataclasses.asdict(p).items()}
