import sys

# SIGTERM is a stop like Ctrl-C from the first moment on (exit 143): also while the commands' modules load.
# A signal that comes while this package itself is imported ends with the same codes (nothing is open yet).
try:
    from .outcome import EXIT_CODES, Outcome, Terminated, terminate_as_interrupt

    terminate_as_interrupt()
    from .cli import run
except KeyboardInterrupt as e:
    try:
        code = EXIT_CODES[Outcome.TERMINATED if isinstance(e, Terminated) else Outcome.INTERRUPTED]
    except NameError:  # before outcome was imported: only Ctrl-C can be the cause
        code = 130
    sys.exit(code)

run()
