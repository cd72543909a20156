"""A deadline on a node's teardown, once its work is safe.

rclpy's node and context teardown call into the DDS layer, which is known to hang on
rare occasions. CI once saw the Foxglove bridge still alive 20 s after its SIGINT, with
nothing left to deliver (where it hung is not known: it did not recur in 100 tries), and
``run_all`` then had to kill it and failed the run. A node whose output is
already delivered or written loses nothing by ending without that teardown, so the last
steps of ``main`` run under :func:`deadline`: past it, every thread's stack goes to stderr
(for a bug report) and the process ends with the exit code it would have returned.
"""

import contextlib
import faulthandler
import os
import sys
import threading

#: How long a node's teardown may take before the process ends without it [s]. It is
#: well under run_all's 20 s before a kill; a normal teardown takes under 0.5 s.
TEARDOWN_TIMEOUT_S = 8.0


@contextlib.contextmanager
def deadline(prog, exit_code=0, timeout_s=TEARDOWN_TIMEOUT_S):
    """Run the block; if it has not finished after ``timeout_s``, print why and the stacks
    of all threads to stderr and end the process at once with ``exit_code``.

    Only for the last steps of a process (``os._exit`` skips the rest): use it after
    anything that must not be cut short (an MCAP being closed) has finished.
    """
    finished = threading.Event()

    def watch():
        if finished.wait(timeout_s):
            return
        sys.stdout.flush()
        print(f'{prog}: shutdown did not finish in {timeout_s:g} s; its output is complete, '
              'so the process ends without it. The threads were:', file=sys.stderr,
              flush=True)
        faulthandler.dump_traceback(file=sys.stderr, all_threads=True)
        sys.stderr.flush()
        os._exit(exit_code)

    threading.Thread(target=watch, name=f'{prog}-shutdown-deadline', daemon=True).start()
    try:
        yield
    finally:
        finished.set()


def end_node(prog, node, exit_code=0):
    """The last step of a node's ``main``: destroy ``node`` (if any) and shut rclpy down,
    under :func:`deadline`."""
    import rclpy
    with deadline(prog, exit_code=exit_code):
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
