"""The one latest-value mailbox: as the frame ring (unique keys, bounded, drop-oldest), as a
bus subscription (a newer value per key supersedes) and as the MQTT outbox (put back)."""

from __future__ import annotations

import asyncio

import pytest

from roompose.poses import Mailbox, MailboxClosed


async def test_unique_keys_drop_the_oldest_and_count() -> None:
    box: Mailbox[int, str] = Mailbox(3)
    for i in range(7):
        box.put(i, f"f{i}")
    assert (box.pushed, box.evicted, box.superseded, box.dropped, len(box)) == (7, 4, 0, 4, 3)
    assert [await box.get() for _ in range(3)] == [(4, "f4"), (5, "f5"), (6, "f6")]
    getter = asyncio.create_task(box.get())
    await asyncio.sleep(0)
    box.put(9, "f9")
    assert await getter == (9, "f9")
    box.put(10, "f10")
    box.close()
    assert await box.get() == (10, "f10")  # closing drains what is there first
    with pytest.raises(MailboxClosed):
        await box.get()


async def test_a_newer_value_supersedes_and_put_back_yields_to_it() -> None:
    box: Mailbox[str, int] = Mailbox(2)
    assert box.put("a", 1) is None
    box.put("b", 1)
    assert box.put("a", 2) == 1  # superseded, and "a" is now the newest key
    assert box.superseded == 1 and [k for k in box._items] == ["b", "a"]
    assert box.put("c", 1) == 1  # full: the oldest key ("b") is evicted
    assert await box.get() == ("a", 2)
    box.put_back("a", 2)  # unsent: back to the front
    assert await box.get() == ("a", 2)
    box.put("a", 3)
    box.put_back("a", 2)  # a newer "a" arrived meanwhile: the old one is dropped
    assert box.superseded == 2 and await box.get() == ("c", 1) and await box.get() == ("a", 3)
    assert box.clear() == 0
