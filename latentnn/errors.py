"""The one exception type the CLI turns into a single clear error line."""


class LatentnnError(Exception):
    """Bad input or environment: the message says what is wrong and what to do."""
