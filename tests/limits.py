"""A time limit for one test case: SIGALRM raises TimeoutError in the test, so a hang fails instead of stalling."""

import contextlib
import signal


@contextlib.contextmanager
def alarm(seconds: int):
    """Raise TimeoutError in the main thread when the block runs longer than `seconds`."""

    def expired(*_):
        raise TimeoutError(f"test case exceeded {seconds} s")

    old = signal.signal(signal.SIGALRM, expired)
    signal.alarm(seconds)
    try:
        yield
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)
