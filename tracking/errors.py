"""Re-export of the shared user-error type (defined in :mod:`stereo.errors`)."""

from stereo.errors import InputError

__all__ = ["InputError"]
