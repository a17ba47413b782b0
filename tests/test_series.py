import numpy as np

from labrig.loop.series import Column


def test_a_column_holds_what_was_appended_past_its_capacity():
    c = Column(capacity=3)
    xs = [0.5 * k for k in range(10)]
    for x in xs:
        c.append(x)
    assert len(c) == 10
    np.testing.assert_array_equal(np.asarray(c), xs)
    np.testing.assert_array_equal(c.values, xs)
    assert np.asarray(c, dtype=np.float32).dtype == np.float32


def test_reserve_keeps_the_values_and_a_view_sees_only_the_filled_part():
    c = Column(capacity=2)
    c.append(1.0)
    c.append(2.0)
    c.reserve(100)
    c.append(3.0)
    assert np.asarray(c).tolist() == [1.0, 2.0, 3.0]
    assert np.asarray(c, copy=True) is not c.values
