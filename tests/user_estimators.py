"""Source text of a user's estimator module, written to a file outside the package by the tests
of estimator specs (``path.py:Name``, ``module:Name``) and of the evaluate script."""

#: `HoldPrior`: the prior mean at every report, no covariance; built from an env or a model.
HOLD_PRIOR_SOURCE = '''
"""A user's estimators, outside the repository."""


class HoldPrior:
    """The prior mean at every report (no covariance)."""

    def __init__(self, model):
        self.model = model

    @classmethod
    def from_env(cls, env):
        return cls(env.unwrapped.model)

    def reset(self, obs, info):
        return self.model.prior_mean.copy()

    def estimate(self, obs):
        return self.model.prior_mean.copy()
'''
