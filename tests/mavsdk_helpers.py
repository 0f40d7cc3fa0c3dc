"""Shared by the MAVSDK (4.x asyncio) tests: the first item of a MAVSDK subscription that passes a test."""

from __future__ import annotations

import asyncio


async def first(agen, timeout_s: float, cond=lambda x: True):
    """First value of the async generator ``agen`` for which ``cond`` holds, within ``timeout_s``."""
    async def run():
        async for x in agen:
            if cond(x):
                return x
    return await asyncio.wait_for(run(), timeout_s)
