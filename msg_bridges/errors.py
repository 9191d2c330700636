"""The one exception type every bridge raises on bad input."""


class BridgeError(ValueError):
    """A message could not be converted: names the field and the offending value.

    ``kind`` is a short stable tag for the class of fault (e.g. ``'encoding'``, ``'step'``,
    ``'size'``, ``'nan'``, ``'command'``) so nodes can throttle one log line per kind.
    """

    def __init__(self, kind: str, message: str):
        super().__init__(message)
        self.kind = kind
