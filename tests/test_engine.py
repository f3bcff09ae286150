"""The executor: order, failure isolation, process pool."""

import pytest

from socnav_data.engine import run_items
from socnav_data.errors import ConfigError, EpisodeError


def _work(x: int) -> int:
    if x == 3:
        raise EpisodeError(f"item{x}", "poses", "broken on purpose")
    if x == 5:
        raise ZeroDivisionError("boom")
    return x * x


@pytest.mark.parametrize("workers", [1, 2])
def test_failures_are_recorded_and_the_rest_goes_on(workers):
    items = [(f"i{x}", x) for x in range(8)]
    res = list(run_items(_work, items, workers=workers, progress=False))
    assert [r.item_id for r in res] == [f"i{x}" for x in range(8)]
    assert [r.value for r in res if r.ok] == [0, 1, 4, 16, 36, 49]
    bad = {r.item_id: r for r in res if not r.ok}
    assert bad["i3"].code == "bad_episode" and "item3 [poses]: broken on purpose" in bad["i3"].message
    assert bad["i5"].code == "unexpected_error" and "ZeroDivisionError" in bad["i5"].message


def test_unknown_engine_is_a_config_error():
    with pytest.raises(ConfigError, match="unknown engine"):
        list(run_items(_work, [("a", 1)], engine="spark"))


def _crash_on_2(x: int) -> int:
    if x == 2:
        import os

        os._exit(1)  # the worker process dies, as on a segfault or an OOM kill
    return x + 100


def test_a_crashing_worker_fails_only_its_own_item():
    items = [(f"i{x}", x) for x in range(7)]
    res = list(run_items(_crash_on_2, items, workers=2, progress=False))
    assert [r.item_id for r in res] == [f"i{x}" for x in range(7)]
    assert [r.item_id for r in res if not r.ok] == ["i2"]
    assert res[2].code == "worker_died" and "died" in res[2].message
    assert [r.value for r in res if r.ok] == [100, 101, 103, 104, 105, 106]


def _unpicklable_result(x: int):
    return (lambda: x) if x == 1 else x


def test_an_unpicklable_result_fails_only_its_item():
    res = list(run_items(_unpicklable_result, [(f"i{x}", x) for x in range(4)], workers=2, progress=False))
    assert [r.ok for r in res] == [True, False, True, True]
    assert res[1].code == "transport_error"


def test_several_crashes_and_all_crashing():
    items = [(f"i{x}", x) for x in (2, 0, 2, 1, 2)]
    res = list(run_items(_crash_on_2, items, workers=2, progress=False))
    assert [r.ok for r in res] == [False, True, False, True, False]
    assert all(r.code == "worker_died" for r in res if not r.ok)
