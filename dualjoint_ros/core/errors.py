"""
The core's two kinds of refusal, so that callers catch a kind rather than a module's error.

Every error a core class raises about its settings (a gain, a geometry, a profile, a
parameter) derives from :class:`ConfigurationError`: a node turns it into a refused parameter
or a refused configuration, in one place.  An error about one sample's values (a length
outside the physical range) derives from :class:`InputError`: a node counts it as a dropped
message.  Both are ValueErrors, as before.  Anything else raised while handling a sample is
a defect, not bad input.
"""

__all__ = ['ConfigurationError', 'InputError']


class ConfigurationError(ValueError):
    """A setting is refused: the text names the setting and what is allowed."""


class InputError(ValueError):
    """One sample's values are refused: the text names the value and why."""
