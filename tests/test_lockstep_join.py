"""cdpr_common.lockstep.StampJoin: steps complete in stamp order only when every input is there."""

from cdpr_common.lockstep import StampJoin


def test_join_completes_in_order_and_refuses_stale_stamps():
    join = StampJoin(("a", "b"))
    assert join.add("a", 20, "a20") == []
    assert join.add("a", 10, "a10") == []
    assert join.add("b", 20, "b20") == [(20, {"a": "a20", "b": "b20"})]
    assert join.is_stale(10) and join.is_stale(20) and not join.is_stale(30)
    assert join.buffers == {"a": {}, "b": {}}  # a10 dropped: older than the completed step
    assert join.add("b", 30, None) == []
    assert join.add("a", 30, "a30") == [(30, {"a": "a30", "b": None})]


def test_join_buffer_is_bounded():
    join = StampJoin(("a", "b"), limit=3)
    for stamp in range(10):
        join.add("a", stamp, stamp)
    assert sorted(join.buffers["a"]) == [7, 8, 9]
