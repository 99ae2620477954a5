import sys

from .outcome import EXIT_CODES, Outcome, Terminated, terminate_as_interrupt

# SIGTERM is a stop like Ctrl-C from the first moment on (exit 143): also while the commands' modules load
terminate_as_interrupt()
try:
    from .cli import run
except KeyboardInterrupt as e:
    sys.exit(EXIT_CODES[Outcome.TERMINATED if isinstance(e, Terminated) else Outcome.INTERRUPTED])

run()
