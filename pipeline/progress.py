"""Progress bars for stages that take more than a second.

On stderr, only when it is a terminal (``disable=None``), and off everywhere with
``TQDM_DISABLE=1`` (campaign workers set it: their bars would interleave).
"""

from __future__ import annotations

from tqdm import tqdm



def progress(iterable=None, *, desc: str, total: int | None = None, unit: str = "it", position: int | None = None):
    """A transient tqdm bar over ``iterable`` (or a manual one with ``.update()`` when None);
    position: its line when several bars run at once (one per camera)."""
    return tqdm(iterable, desc=desc, total=total, unit=unit, leave=False, disable=None, position=position)
