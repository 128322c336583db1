"""User-facing errors: the CLI prints them as one line and exits with code 2."""


class UserError(ValueError):
    """Bad input from the user (unknown name, bad budget, malformed file...)."""


class NumericalFault(RuntimeError):
    """A loss or an observation became NaN or inf: the run stops, its last good checkpoint stays."""


class CheckpointError(UserError):
    """A checkpoint that is incomplete, corrupted or fails its integrity manifest; refused before loading."""
