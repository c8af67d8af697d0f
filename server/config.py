"""The console's one TOML file: ``[geometry]``, ``[indexer]`` and ``[serial]`` (DESIGN.md)."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from stewart_core.config import Section, format_table, load_toml
from stewart_core.errors import ConfigError
from stewart_core.geometry import PlatformGeometry
from stewart_core.indexer import IndexerConfig

BAUD_RATES = (1200, 2400, 4800, 9600, 19200, 38400, 57600, 115200)


@dataclass(frozen=True)
class SerialConfig:
    """The RS-232 line (PROTOCOL.md): 8N1, no flow control, echo on."""

    port: str = ""
    baud: int = 9600
    reply_timeout_s: float = 0.2
    lookahead_s: float = 1.0

    @classmethod
    def from_section(cls, values: dict[str, Any] | None) -> SerialConfig:
        d = cls()
        s = Section("serial", values)
        baud = s.getint("baud", d.baud)
        if baud not in BAUD_RATES:
            raise ConfigError(f"serial.baud = {baud} must be one of {list(BAUD_RATES)}")
        config = cls(
            port=s.getstr("port", d.port),
            baud=baud,
            reply_timeout_s=s.getfloat("reply_timeout_s", d.reply_timeout_s, above=0.0, maxval=60),
            lookahead_s=s.getfloat("lookahead_s", d.lookahead_s, above=0.0, maxval=60),
        )
        s.check_unknown()
        return config

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


@dataclass(frozen=True)
class ConsoleConfig:
    geometry: PlatformGeometry = field(default_factory=PlatformGeometry)
    indexer: IndexerConfig = field(default_factory=IndexerConfig)
    serial: SerialConfig = field(default_factory=SerialConfig)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> ConsoleConfig:
        unknown = sorted(set(data) - {"geometry", "indexer", "serial"})
        if unknown:
            raise ConfigError(f"unknown table(s): {', '.join(unknown)}")
        return cls(
            geometry=PlatformGeometry.from_section(data.get("geometry")),
            indexer=IndexerConfig.from_section(data.get("indexer")),
            serial=SerialConfig.from_section(data.get("serial")),
        )

    @classmethod
    def from_toml(cls, path: str | Path) -> ConsoleConfig:
        return cls.from_dict(load_toml(path))

    def to_dict(self) -> dict[str, Any]:
        return {
            "geometry": self.geometry.to_dict(),
            "indexer": self.indexer.to_dict(),
            "serial": self.serial.to_dict(),
        }

    def to_toml(self) -> str:
        return "\n".join(format_table(name, values) for name, values in self.to_dict().items())
