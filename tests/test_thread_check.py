"""The suite's thread check (tests/conftest.py): it names a thread left running, and waits for one that is ending."""
import threading

from conftest import threads_left_behind


def test_the_thread_check_names_a_thread_left_running_and_waits_for_one_that_is_ending():
    before = set(threading.enumerate())
    stop = threading.Event()
    left_running = threading.Thread(target=stop.wait, name="left running")
    ending = threading.Timer(0.2, lambda: None)  # ends 0.2 s from now, within the check's wait
    left_running.start()
    ending.start()
    try:
        assert threads_left_behind(before, within_s=1.0) == [left_running]
        assert not ending.is_alive()
    finally:
        stop.set()
        left_running.join()
    assert threads_left_behind(before, within_s=1.0) == []


def test_the_thread_check_lets_only_the_named_process_wide_pools_live_on():
    before = set(threading.enumerate())
    stop = threading.Event()
    pool = threading.Thread(target=stop.wait, name="Dask-Offload_0")  # the name Dask gives it
    other = threading.Thread(target=stop.wait, name="a test's own")
    pool.start()
    other.start()
    try:
        assert threads_left_behind(before, within_s=0.1) == [other]
    finally:
        stop.set()
        pool.join()
        other.join()
