"""BoundedMemo: least recently used out first, bounded by the bytes it is told each value holds."""

from pneuservo.sim.memo import BoundedMemo


def test_the_least_recently_used_entry_goes_first_when_the_bytes_run_over():
    memo = BoundedMemo(100)
    memo.put("a", 1, 40)
    memo.put("b", 2, 40)
    assert memo.get("a") == 1  # "a" is now the most recently used
    memo.put("c", 3, 40)  # 120 bytes: "b" goes
    assert memo.get("b") is None and memo.get("a") == 1 and memo.get("c") == 3


def test_a_value_larger_than_the_memo_is_not_kept_and_a_replaced_key_is_counted_once():
    memo = BoundedMemo(100)
    memo.put("big", 1, 101)
    assert memo.get("big") is None
    memo.put("a", 1, 60)
    memo.put("a", 2, 60)  # replaces: 60 bytes held, not 120
    memo.put("b", 3, 40)
    assert memo.get("a") == 2 and memo.get("b") == 3
    memo.clear()
    assert memo.get("a") is None
