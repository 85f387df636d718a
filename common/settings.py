"""Settings: one TOML file per deployment, overridden by ANCHORBOT_<SECTION>__<KEY> environment variables.

Every service reads the common sections ([robot], [zenoh], [runtime], [log]) and its own section
([base], [vision], ...), whose model lives in the service's own package; `service_settings()` glues
them into one pydantic-settings class. `load_settings()` validates at start and raises
`SettingsError` with one readable paragraph that names the field, the bad value and where it came
from (file or environment variable), instead of a pydantic traceback.

Precedence: environment > TOML file > defaults. Lists and tables in the environment are JSON,
e.g. ANCHORBOT_ZENOH__CONNECT='["tcp/10.0.0.2:7447"]'.
"""
from __future__ import annotations

import contextvars
import os
import tomllib
from pathlib import Path
from typing import Any, Literal, Mapping, TypeVar

from pydantic import BaseModel, ConfigDict, Field, ValidationError, create_model
from pydantic.fields import FieldInfo
from pydantic_settings import BaseSettings, EnvSettingsSource, PydanticBaseSettingsSource, SettingsConfigDict
from pydantic_settings.sources.utils import parse_env_vars

from anchorbot.common.robot_geometry import RobotGeometry

ENV_PREFIX = "ANCHORBOT_"
ENV_DELIMITER = "__"
CONFIG_ENV = "ANCHORBOT_CONFIG"
# The folder holding common/, services/, tools/ and config/: the checkout's root, or the installed
# anchorbot package (the wheel ships config/ as anchorbot.config), so the defaults resolve from any cwd.
PROJECT_ROOT = Path(__file__).resolve().parents[1]
DEFAULT_CONFIG = PROJECT_ROOT / "config" / "sim.toml"

# Sections of the services and tools that share one deployment file. A service ignores the others'
# sections; any other top-level key is reported as unknown (a typo must not pass silently).
SERVICE_SECTIONS: tuple[str, ...] = ("base", "vision", "anchoring", "sim", "dashboard", "record", "up")


class Section(BaseModel):
    """Base of every settings section: frozen, and unknown keys are errors."""

    model_config = ConfigDict(frozen=True, extra="forbid")


class RobotSection(Section):
    """Which robot this is (the <robot> in every key anchorbot/<robot>/...) and its body ([robot.geometry])."""

    name: str = Field("sim", pattern=r"^[A-Za-z0-9_\-]+$", description="robot name in the key expressions")
    geometry: RobotGeometry = Field(default_factory=RobotGeometry,
                                    description="wheels, encoders, drive node ids, laser pose, camera height")


class ZenohSection(Section):
    """How this process joins the Zenoh network (explicit endpoints; multicast scouting off by default)."""

    mode: Literal["peer", "client"] = "peer"
    listen: list[str] = Field(default_factory=list, description="endpoints to listen on, e.g. tcp/0.0.0.0:7447")
    connect: list[str] = Field(default_factory=list, description="endpoints of peers or routers to connect to")
    multicast_scouting: bool = False
    listen_exit_on_failure: bool = Field(
        True, description="false: a listen endpoint that cannot be bound is skipped (several services "
                          "on one machine sharing one file: the first binds the well-known port)")
    config_file: Path | None = Field(None, description="zenoh json5 file (relative: to the settings file's "
                                                        "folder); the keys above override it")


class RuntimeSection(Section):
    """The service runtime: queue depths and the health period."""

    health_period_s: float = Field(1.0, gt=0.0, le=60.0)
    sensor_queue_depth: int = Field(4, ge=1, le=10_000, description="per sensor input; oldest dropped when full")
    command_queue_depth: int = Field(64, ge=1, le=10_000, description="per command input; FIFO, never dropped")
    command_block_s: float = Field(
        0.5, ge=0.0, le=10.0, description="how long a full command queue holds the transport thread "
                                         "before the command is dropped (and counted)")
    clock: Literal["system", "sim"] = Field(
        "system", description='stamps from the system clock, or "sim": from the simulator\'s sim/clock '
                              'ticks (anchorbot.common.clock.BusClock; timers and heartbeats stay on wall time)')


class LogSection(Section):
    level: Literal["DEBUG", "INFO", "WARNING", "ERROR"] = "INFO"
    reject_log_period_s: float = Field(5.0, gt=0.0, description="at most one log line per key per period")


class SettingsError(ValueError):
    """Settings that cannot be used, explained in one paragraph."""


# Keys that described the robot's body per service before [robot.geometry] (one definition for all).
MOVED_TO_GEOMETRY: dict[tuple[str, ...], str] = {
    **{("base", "can", k): k for k in ("node_ids", "wheel_radius_m", "wheel_base_m", "counts_per_rev",
                                       "max_wheel_speed_mps")},
    **{("sim", k): k for k in ("node_ids", "wheel_radius_m", "wheel_base_m", "counts_per_rev",
                               "max_wheel_speed_mps")},
    ("vision", "camera_height_m"): "camera_height_m",
    ("anchoring", "camera_height_m"): "camera_height_m",
}


def _moved_key(data: Mapping[str, Any], env: Mapping[str, str], path: Path) -> str | None:
    """One line for a robot-body key still set in a service's section (file or environment)."""
    upper = {k.upper(): k for k in env}
    for loc, new in MOVED_TO_GEOMETRY.items():
        found, _ = _lookup(data, loc)
        where = f"settings file {path}" if found else None
        if where is None and _env_name(loc) in upper:
            where = f"environment variable {upper[_env_name(loc)]}"
        if where is not None:
            return (f"Setting '{'.'.join(loc)}' in {where} has moved: the robot's geometry is set once for "
                    f"every service, as [robot.geometry] {new} (environment ANCHORBOT_ROBOT__GEOMETRY__"
                    f"{new.upper()}). Move it there.")
    return None


_toml_data: contextvars.ContextVar[dict[str, Any]] = contextvars.ContextVar("anchorbot_toml", default={})  # noqa: B039 (read as a copy)
_env_data: contextvars.ContextVar[Mapping[str, str] | None] = contextvars.ContextVar("anchorbot_env", default=None)


class _EnvSource(EnvSettingsSource):
    """ANCHORBOT_* variables from the mapping load_settings was given (os.environ by default)."""

    def _load_env_vars(self) -> Mapping[str, str | None]:
        env = _env_data.get()
        return parse_env_vars(os.environ if env is None else env, self.case_sensitive,
                              self.env_ignore_empty, self.env_parse_none_str)


class _TomlSource(PydanticBaseSettingsSource):
    """The already-parsed TOML file (parsed by load_settings so syntax errors read well)."""

    def get_field_value(self, field: FieldInfo, field_name: str) -> tuple[Any, str, bool]:
        return None, field_name, False

    def __call__(self) -> dict[str, Any]:
        return dict(_toml_data.get())


class RobotSettings(BaseSettings):
    """The sections every service reads; a service adds its own with service_settings()."""

    model_config = SettingsConfigDict(env_prefix=ENV_PREFIX, env_nested_delimiter=ENV_DELIMITER,
                                      extra="forbid", frozen=True, case_sensitive=False)
    robot: RobotSection = Field(default_factory=RobotSection)
    zenoh: ZenohSection = Field(default_factory=ZenohSection)
    runtime: RuntimeSection = Field(default_factory=RuntimeSection)
    log: LogSection = Field(default_factory=LogSection)

    @classmethod
    def settings_customise_sources(cls, settings_cls, init_settings, env_settings, dotenv_settings,
                                   file_secret_settings):
        return (init_settings, _EnvSource(settings_cls), _TomlSource(settings_cls))


S = TypeVar("S", bound=RobotSettings)


def service_settings(section: str, model: type[BaseModel]) -> type[RobotSettings]:
    """A settings class with the common sections plus `[section]` validated by `model`."""
    if section in RobotSettings.model_fields:
        raise ValueError(f"section name {section!r} is taken by a common section")
    return create_model(  # type: ignore[call-overload]
        f"{section.title()}Settings", __base__=RobotSettings,
        **{section: (model, Field(default_factory=model))},
    )


def config_path(explicit: str | Path | None = None, env: Mapping[str, str] | None = None) -> Path:
    """The settings file: --config if given, else $ANCHORBOT_CONFIG, else config/sim.toml."""
    env = os.environ if env is None else env
    if explicit:
        return Path(explicit)
    if env.get(CONFIG_ENV):
        return Path(env[CONFIG_ENV])
    return DEFAULT_CONFIG


def _env_name(loc: tuple[Any, ...]) -> str:
    return ENV_PREFIX + ENV_DELIMITER.join(str(p) for p in loc).upper()


def _env_origin(loc: tuple[Any, ...], env: Mapping[str, str]) -> str | None:
    """The environment variable that set loc (or one of its parents), if any."""
    upper = {k.upper(): k for k in env}
    for n in range(len(loc), 0, -1):
        name = _env_name(loc[:n])
        if name in upper:
            return upper[name]
    return None


def _lookup(data: Mapping[str, Any], loc: tuple[Any, ...]) -> tuple[bool, Any]:
    cur: Any = data
    for part in loc:
        if isinstance(cur, Mapping) and part in cur:
            cur = cur[part]
        elif isinstance(cur, list) and isinstance(part, int) and part < len(cur):
            cur = cur[part]
        else:
            return False, None
    return True, cur


def _explain(exc: ValidationError, cls: type[RobotSettings], path: Path, data: dict[str, Any],
             env: Mapping[str, str]) -> str:
    err = exc.errors()[0]
    loc = tuple(err.get("loc", ()))
    dotted = ".".join(str(p) for p in loc) or "<root>"
    env_var = _env_origin(loc, env)
    where = f"environment variable {env_var}" if env_var else f"settings file {path}"
    more = exc.error_count() - 1
    tail = f" ({more} more problem{'s' if more > 1 else ''} after this one)" if more else ""
    if err.get("type") == "extra_forbidden":
        section_model: Any = cls
        for part in loc[:-1]:
            field = section_model.model_fields.get(str(part)) if hasattr(section_model, "model_fields") else None
            section_model = field.annotation if field is not None else None
        known = sorted(section_model.model_fields) if hasattr(section_model, "model_fields") else []
        scope = f"[{'.'.join(str(p) for p in loc[:-1])}]" if len(loc) > 1 else "the top level"
        return (f"Unknown setting '{dotted}' in {where}: {scope} has no key '{loc[-1]}'"
                f"{' (known keys: ' + ', '.join(known) + ')' if known else ''}. Remove it or fix "
                f"its spelling{tail}.")
    found, value = _lookup(data, loc)
    if env_var:
        value, found = env[env_var], True
    shown = repr(value) if found else repr(err.get("input"))
    return (f"Invalid setting '{dotted}' = {shown} in {where}: {err.get('msg')}. Fix the value, or "
            f"remove it to use the default{tail}.")


def read_toml(path: Path) -> dict[str, Any]:
    try:
        with open(path, "rb") as f:
            return tomllib.load(f)
    except FileNotFoundError:
        raise SettingsError(f"Settings file {path} not found (working directory {Path.cwd()}). Pass "
                            f"--config PATH or set {CONFIG_ENV}; the simulated robot's file is "
                            f"{DEFAULT_CONFIG}.") from None
    except tomllib.TOMLDecodeError as exc:
        raise SettingsError(f"Settings file {path} is not valid TOML: {exc}.") from None
    except OSError as exc:
        raise SettingsError(f"Settings file {path} cannot be read: {exc}.") from None


def load_settings(cls: type[S] = RobotSettings, path: str | Path | None = None,  # type: ignore[assignment]
                  env: Mapping[str, str] | None = None) -> S:
    """Read `path` (see config_path), apply ANCHORBOT_* environment overrides, validate with `cls`.

    Raises SettingsError naming the field, the value and the file or variable it came from.
    """
    env = dict(os.environ if env is None else env)
    file = config_path(path, env)
    data = read_toml(file)
    own = set(cls.model_fields)
    for name in list(data):
        if name not in own and name in SERVICE_SECTIONS:
            del data[name]  # another service's section
    moved = _moved_key(data, {k: v for k, v in env.items()
                              if not any(k.upper().startswith(_env_name((s,)) + ENV_DELIMITER)
                                         for s in SERVICE_SECTIONS if s not in own)}, file)
    if moved:
        raise SettingsError(moved)
    toml_token, env_token = _toml_data.set(data), _env_data.set(env)
    try:
        settings = cls()
    except ValidationError as exc:
        raise SettingsError(_explain(exc, cls, file, data, env)) from None
    finally:
        _toml_data.reset(toml_token)
        _env_data.reset(env_token)
    zenoh_file = settings.zenoh.config_file
    if zenoh_file is not None and not zenoh_file.is_absolute():  # relative to the settings file, not the CWD
        zenoh = settings.zenoh.model_copy(update={"config_file": (file.parent / zenoh_file).resolve()})
        settings = settings.model_copy(update={"zenoh": zenoh})
    return settings
