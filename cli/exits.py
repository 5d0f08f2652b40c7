"""The exit codes of every `coopsense` command: 0 done, 1 a part failed, 2 bad input,
130 interrupted (128 + SIGINT, as shells count it)."""

EXIT_OK, EXIT_FAILED, EXIT_USAGE, EXIT_INTERRUPTED = 0, 1, 2, 130
