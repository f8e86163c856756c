"""The one error type for user mistakes (bad files, bad arguments), shared by every package.

It lives in ``stereo`` because that is the first stage of the pipeline: ``tracking`` and ``app`` import
it from here, so data and dependencies keep flowing one way (stereo → tracking → app).
"""


class InputError(Exception):
    """A user mistake: the message names the file or argument, what was expected and what was found.

    The command line prints it as one line and exits with status 2; anything else stays a traceback.
    """
