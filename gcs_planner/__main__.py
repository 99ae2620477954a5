import sys

# SIGINT and SIGTERM end the start-up at once with 130 / 143 (outcome.exit_at_once_on_signals): also while the
# commands' modules load. One that comes while this package itself is imported ends with the same codes.
try:
    from .outcome import exit_at_once_on_signals

    exit_at_once_on_signals()
    from .cli import run
except KeyboardInterrupt:  # Ctrl-C before that handler was in place (SIGTERM's default ends the process)
    sys.exit(130)

run()
