"""What a Python program relies on while a run goes: the GIL is free, one
model serves several threads, progress arrives, and Ctrl-C stops it."""

import _thread
import signal
import threading

import numpy as np
import pytest

from conftest import crop


def pair():
    return crop("case-b", "left"), crop("case-b", "right")


def test_other_threads_run_during_inference(model):
    ticks = []
    stop = threading.Event()

    def counter():
        while not stop.is_set():
            ticks.append(1)
            stop.wait(0.001)

    thread = threading.Thread(target=counter)
    thread.start()
    try:
        before = len(ticks)
        model.disparity(*pair(), iters=4)
        during = len(ticks) - before
    finally:
        stop.set()
        thread.join()
    # A run takes hundreds of milliseconds; with the GIL held the counter
    # would not move at all.
    assert during >= 20, during


def test_two_threads_on_one_model_agree(model):
    expected = model.disparity(*pair(), iters=2)
    results = [None, None]

    def run(i):
        results[i] = model.disparity(*pair(), iters=2)

    threads = [threading.Thread(target=run, args=(i,)) for i in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    for r in results:
        assert np.array_equal(r, expected)


def test_callback_sees_every_iteration(model):
    seen = []
    model.infer(*pair(), iters=3, lr_check=1.0, callback=lambda i, n: seen.append((i, n)))
    assert seen == [(i, 6) for i in range(1, 7)]


def test_an_exception_in_the_callback_stops_the_run(model):
    def fail(i, n):
        if i == 1:
            raise RuntimeError("enough")

    with pytest.raises(RuntimeError, match="enough"):
        model.disparity(*pair(), iters=5, callback=fail)


@pytest.fixture
def python_sigint_handler():
    """Python's own SIGINT handler for the test. A shell starts background
    jobs with SIGINT ignored, and Python then keeps it ignored, so a CI run
    launched with `&` would see no Ctrl-C at all."""
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    yield
    signal.signal(signal.SIGINT, previous)


def test_ctrl_c_stops_within_one_iteration(model, python_sigint_handler):
    seen = []

    def interrupt_at_two(i, n):
        seen.append(i)
        if i == 2:
            # What Ctrl-C does: flag SIGINT for the main thread.
            _thread.interrupt_main()

    with pytest.raises(KeyboardInterrupt):
        model.disparity(*pair(), iters=30, callback=interrupt_at_two)
    # The flag is seen before iteration 3 starts.
    assert seen[-1] <= 3, seen
