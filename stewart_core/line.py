"""The RS-232 line's timing (PROTOCOL.md): character time at the baud, the share kept for polls.

At 8N1 a character is 10 bit times (1.0417 ms at 9600 baud). Only the host → chain direction
counts for a plan's commands: their echo comes back on the other wire. Position polls (``W3``)
go out on the same host → chain wire and their replies share the return wire with the echo, so a
plan may fill at most ``1 − reserve`` of the line; the rest stays free for polls.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .config import check_bounds
from .errors import ConfigError

#: The standard rates a serial port accepts (the console's ``serial.baud`` choices).
BAUD_RATES = (1200, 2400, 4800, 9600, 19200, 38400, 57600, 115200)

#: Share of the line left free for position polls. At 9600 baud a broadcast ``W3`` poll is 3
#: characters out and 63 back (echo + six 10-character replies): 10 % of the line leaves room for
#: about one poll round per second on the return wire even when the commands' echo fills the rest.
DEFAULT_RESERVE = 0.10


@dataclass(frozen=True)
class LineModel:
    """One serial line: ``baud`` (8N1) and the ``reserve`` fraction kept free for polls."""

    baud: int = 9600
    reserve: float = DEFAULT_RESERVE

    def __post_init__(self) -> None:
        if isinstance(self.baud, bool) or not isinstance(self.baud, int):
            raise ConfigError(f"line.baud = {self.baud!r} must be an integer")
        if self.baud not in BAUD_RATES:
            raise ConfigError(f"line.baud = {self.baud} must be one of {list(BAUD_RATES)}")
        check_bounds("line.reserve", self.reserve, minval=0.0, maxval=0.9)

    @property
    def char_time(self) -> float:
        """Seconds per character on the wire: 10 bit times (start, 8 data, stop)."""
        return 10.0 / self.baud

    @property
    def budget(self) -> float:
        """Share of the line a plan's commands may occupy."""
        return 1.0 - self.reserve

    def wire_time(self, nbytes: int) -> float:
        """Seconds ``nbytes`` characters take on the wire."""
        return nbytes * self.char_time

    def send_time(self, nbytes: int) -> float:
        """Line time a plan must allow for ``nbytes`` characters, the poll reserve included."""
        return nbytes * self.char_time / self.budget


def line_free_times(ready: ArrayLike, cost: ArrayLike, free_at: float = 0.0) -> NDArray[np.float64]:
    """When the line is free again after each of a run of commands sent in order.

    c_k = max(c_{k−1}, r_k) + cost_k from c_{−1} = ``free_at``, with r_k the earliest a
    command may start: a max-plus recursion, solved for every k at once as a running maximum
    of prefix sums (a stream has over 100,000 commands).
    """
    ready, cost = np.asarray(ready, dtype=float), np.asarray(cost, dtype=float)
    total = np.cumsum(cost)
    free: NDArray[np.float64] = total + np.maximum(
        free_at, np.maximum.accumulate(ready - (total - cost))
    )
    return free
