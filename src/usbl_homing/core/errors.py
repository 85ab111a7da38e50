"""The package's input error: one line naming the field (or option), the value and what is
allowed. Defined here, below everything, so that every layer can raise it."""


class ScenarioError(ValueError):
    """A scenario that cannot be run: the message names the field and what is allowed."""
