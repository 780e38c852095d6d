"""Edge-detection state per channel, cleanup's argument checks and virtual time for threaded scripts.

Written from RPi.GPIO's documented behaviour (its source/event_gpio.c and py_gpio.c, summarised
in the project's Pi reference notes): one record per channel survives between wait_for_edge calls
and keeps the time of the last accepted edge; the two "Conflicting edge detection" errors; the
record goes with remove_event_detect and cleanup.
"""
import threading
import time

import pytest

from qavoid.pi import sim
from pi_scripts.threadcheck import no_threads_left  # noqa: F401 (autouse: no thread outlives a test)


@pytest.fixture
def vgpio():
    """RPi.GPIO on a virtual clock with BCM 17 (output) wired to BCM 27 (input), installed."""
    board = sim.Board(clock=sim.VirtualClock())
    board.connect(17, 27)
    G = sim.install(board)
    G.setmode(G.BCM)
    G.setup(17, G.OUT, initial=G.LOW)
    G.setup(27, G.IN)
    yield G
    sim.uninstall()


def pulses_later(G, times_levels):
    """A threading.Timer per (seconds, level): writes BCM 17 at those (virtual) times."""
    for t, level in times_levels:
        threading.Timer(t, G.output, (17, level)).start()


def test_a_second_debounced_wait_ignores_a_bounce_within_bouncetime_of_the_first_edge(vgpio):
    G = vgpio
    # rising edges at 0.10, 0.12 (a bounce) and 0.35 s
    pulses_later(G, [(0.10, 1), (0.11, 0), (0.12, 1), (0.13, 0), (0.35, 1)])
    t0 = time.time()
    assert G.wait_for_edge(27, G.RISING, bouncetime=100) == 27
    assert time.time() - t0 == pytest.approx(0.10, abs=1e-3)
    assert G.wait_for_edge(27, G.RISING, bouncetime=100) == 27
    assert time.time() - t0 == pytest.approx(0.35, abs=1e-3)     # not 0.12: the record remembers


def test_a_plain_wait_after_a_debounced_one_is_a_conflict(vgpio):
    G = vgpio
    pulses_later(G, [(0.05, 1)])
    G.wait_for_edge(27, G.RISING, bouncetime=50)
    with pytest.raises(RuntimeError) as e:
        G.wait_for_edge(27, G.RISING, timeout=10)
    assert str(e.value) == "Conflicting edge detection events already exist for this GPIO channel"
    with pytest.raises(RuntimeError) as e:
        G.add_event_detect(27, G.FALLING)
    assert str(e.value) == "Conflicting edge detection already enabled for this GPIO channel"
    G.remove_event_detect(27)                     # the record goes: both are allowed again
    assert G.wait_for_edge(27, G.RISING, timeout=10) is None
    G.remove_event_detect(27)
    G.add_event_detect(27, G.FALLING)


def test_wait_for_edge_is_a_conflict_while_the_channel_has_a_callback(vgpio):
    G = vgpio
    G.add_event_detect(27, G.RISING, callback=lambda ch: None)
    with pytest.raises(RuntimeError, match="^Conflicting edge detection events already exist"):
        G.wait_for_edge(27, G.RISING, timeout=10)


def test_add_event_detect_with_the_same_edge_but_another_bouncetime_is_a_conflict(vgpio):
    G = vgpio
    pulses_later(G, [(0.01, 1)])
    G.wait_for_edge(27, G.RISING, bouncetime=20)
    with pytest.raises(RuntimeError, match="^Conflicting edge detection already enabled"):
        G.add_event_detect(27, G.RISING, bouncetime=30)
    G.add_event_detect(27, G.RISING, bouncetime=20)     # the same edge and bouncetime: allowed


def test_cleanup_removes_the_record_and_its_bounce_memory(vgpio):
    G = vgpio
    pulses_later(G, [(0.01, 1)])
    G.wait_for_edge(27, G.RISING, bouncetime=500)
    G.cleanup(27)
    assert 27 not in G._sim.events.records
    G.setup(27, G.IN)
    G.output(17, 0)
    pulses_later(G, [(0.02, 1)])
    t0 = time.time()
    assert G.wait_for_edge(27, G.RISING, bouncetime=500) == 27     # 20 ms later: accepted
    assert time.time() - t0 == pytest.approx(0.02, abs=1e-3)


def test_cleanup_none_and_other_bad_channels_raise_like_py_gpio_c(vgpio):
    G = vgpio
    for bad in (None, "18", 1.5):
        with pytest.raises(ValueError) as e:
            G.cleanup(bad)
        assert str(e.value) == "Channel must be an integer or list/tuple of integers"
    with pytest.raises(ValueError, match="^Channel must be an integer$"):
        G.cleanup([17, "x"])
    with pytest.raises(ValueError, match="^The channel sent is invalid on a Raspberry Pi$"):
        G.cleanup(54)
    G.cleanup()
    assert G.getmode() is None


def test_callbacks_timers_and_timeouts_share_one_virtual_timeline(vgpio):
    G = vgpio
    seen, done = [], threading.Event()
    G.add_event_detect(27, G.BOTH, callback=lambda ch: seen.append(round(time.time() - t0, 4)))
    t0 = time.time()
    pulses_later(G, [(0.5, 1), (1.25, 0)])
    threading.Timer(2.0, done.set).start()
    assert not done.wait(1.0)                     # Event.wait timeout: virtual 1 s, no Timer yet
    assert done.wait(5.0)
    assert time.time() - t0 == pytest.approx(2.0, abs=1e-3)
    assert seen == [0.5, 1.25]                    # callbacks ran at the edges' virtual times
    worker = threading.Thread(target=time.sleep, args=(3.0,))
    worker.start()
    worker.join(0.5)
    assert worker.is_alive() and time.time() - t0 == pytest.approx(2.5, abs=1e-3)
    worker.join()
    assert time.time() - t0 == pytest.approx(5.0, abs=1e-3)


def test_an_hour_of_virtual_sleep_takes_no_real_time(vgpio):
    real_perf_counter = sim.vtime._saved[(time, "perf_counter")]     # the unpatched clock
    start, t0 = real_perf_counter(), time.time()
    time.sleep(3600)
    assert real_perf_counter() - start < 1.0
    assert time.time() - t0 == pytest.approx(3600, abs=1e-3)
