"""The evaluation's errors: a campaign or a report that cannot run as asked."""

__all__ = ["EvaluationError"]


class EvaluationError(Exception):
    """Base of the evaluation's errors; the command line prints the message, not a traceback."""
