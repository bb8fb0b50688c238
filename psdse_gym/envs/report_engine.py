"""`ReportEngine`: what both episode engines share: B slots of episodes of T scored reports.

A subclass (`psdse_gym.envs.engine.EpisodeEngine`, the classical truth;
`psdse_gym.envs.detailed.engine.DetailedEpisodeEngine`) draws and simulates the episodes at
reset and fills in the arrays below; this class shows them as observations, scores actions
against the truth and tells the truth at the episode's end, the same way for both.

What a subclass sets (B slots, T reports, N scored states, m channels)
-----------------------------------------------------------------------
``config`` (``dtype``, ``reveal_truth``), ``batch_size``, ``n_reports`` (T), ``t_s (T+1,)``,
``model`` and ``_model_stages`` (the model shown to estimators and its private copy with every
stage, both with ``reveal_stages``), ``n_states`` (N), ``angle_index`` (the wrapped entries),
``reward_scale_per_state (N,)``, ``scored_index`` (the states scored: all but those the truth
does not have); per slot ``x_true (B, T+1, N)`` (the truth in the scored
layout), ``errors (B, T, N)``, ``z_obs``, ``mask (B, T+1, m)``, ``stage`` (telemetered),
``true_stage``, ``phase (B, T+1)``, ``k (B,)`` (current report), ``scenarios``, ``load_scales``;
and `state_label`, `action_description`.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np
from numpy.typing import NDArray

from psdse_gym.dynamics.state import state_error
from psdse_gym.errors import ActionError

#: Bound of every entry of the observed measurement vector (values are clipped to it; with
#: per-unit quantities and angles in rad it is never reached in practice).
Z_BOUND = 1e6
#: Bound of every entry of the action space (rad, rad/s, pu).
ACTION_BOUND = 1e3
#: Keys of a step's info while the episode runs (nothing here depends on the truth).
STEP_INFO_KEYS = ("t_s", "report", "stage")


def action_error(actions: NDArray, truth: NDArray, angle_index: NDArray[np.int64] | None = None) -> NDArray[np.float64]:
    """The scored error of ``actions (..., N)`` against ``truth``: the action clipped to
    ``+-ACTION_BOUND`` (Gymnasium's ClipAction semantics: an entry beyond the Box is scored as the
    bound, so a diverging estimate gets a finite error and reward, not an overflow to -inf), minus
    the truth, angles wrapped. The env and the harness's referee both score with it."""
    return state_error(np.clip(actions, -ACTION_BOUND, ACTION_BOUND), truth, angle_index)


class ReportEngine:
    """Observation, scoring and the episode's truth over B slots (see the module docstring)."""

    def _allocate_slots(self) -> None:
        """The per-slot arrays of the module docstring, for ``batch_size`` slots of ``n_reports`` reports
        of ``n_states`` states and ``n_channels`` channels."""
        b, t1, d, m = self.batch_size, self.n_reports + 1, self.n_states, self.n_channels
        self.x_true = np.zeros((b, t1, d))
        self.errors = np.full((b, self.n_reports, d), np.nan)
        self.z_obs = np.zeros((b, t1, m))
        self.mask = np.zeros((b, t1, m), dtype=np.int8)
        self.stage = np.zeros((b, t1), dtype=np.int64)
        self.true_stage = np.zeros((b, t1), dtype=np.int64)
        self.phase = np.zeros((b, t1), dtype=np.int64)
        self.k = np.zeros(b, dtype=np.int64)
        self.scenarios: list = [None] * b
        self.load_scales = np.ones(b)

    def state_label(self, j: int) -> str:
        """What state ``j`` of an action is, in words with its unit (for error messages)."""
        raise NotImplementedError

    @property
    def action_description(self) -> str:
        """The action's layout in words (for error messages)."""
        raise NotImplementedError

    def observation(self, rows: NDArray[np.int64] | slice = slice(None)) -> dict[str, NDArray]:
        """Observations of the current report of ``rows``, each with a leading batch axis.

        The model is shown the stage each observation telemeters, before anyone can read it.
        """
        idx = np.arange(self.batch_size)[rows]
        k = self.k[idx]
        stage = self.stage[idx, k]
        self.model.reveal_stages(idx, stage, self._model_stages)
        dtype = self.config.dtype
        return {
            "z": self.z_obs[idx, k].astype(dtype),
            "mask": self.mask[idx, k].copy(),
            "stage": stage.copy(),
            "t_s": self.t_s[k][:, None].astype(dtype),
        }

    def check_actions(self, actions: NDArray, rows: NDArray[np.int64], finite: bool = True) -> NDArray[np.float64]:
        """Validate actions ``(len(rows), n_states)`` (and that they are finite); `ActionError` names the problem.

        A non-finite entry is refused with the episode slot (``rows``' entry) and the state it
        estimates; finite entries outside the Box are left to `score`, which clips them.
        """
        try:
            a = np.asarray(actions, dtype=np.float64)
        except (TypeError, ValueError):
            raise ActionError(f"action must be numeric, got {type(actions).__name__}") from None
        expected = (len(rows), self.n_states)
        if a.shape != expected:
            if a.shape == expected[1:] and len(rows) == 1:
                a = a[None]
            else:
                raise ActionError(
                    f"action has shape {a.shape}; expected {expected[1:] if len(rows) == 1 else expected} "
                    f"= {self.action_description}"
                )
        bad = ~np.isfinite(a)
        if finite and bad.any():
            i, j = (int(v) for v in np.argwhere(bad)[0])
            state = self.state_label(j)
            episode = f"of env {int(np.asarray(rows)[i])} " if self.batch_size > 1 else ""
            raise ActionError(
                f"action {episode}has a non-finite entry ({a[i, j]}) at index {j}, the {state}; "
                f"an action must be finite (within +-{ACTION_BOUND:g})"
            )
        return a

    def score(self, actions: NDArray[np.float64], rows: NDArray[np.int64]) -> tuple[NDArray, dict[str, NDArray]]:
        """Rewards and step info of ``actions`` for the current reports of ``rows`` (does not advance).

        The errors are kept for the episode's end (`episode_info`); the info holds only
        `STEP_INFO_KEYS` (plus ``true_state`` with ``reveal_truth``). Entries of the actions
        beyond ``+-ACTION_BOUND`` are clipped to it before scoring (rewards and errors are those
        of the clipped action).
        """
        k = self.k[rows]
        err = action_error(actions, self.x_true[rows, k], self.angle_index)
        self.errors[rows, k] = err
        scored = self.scored_index
        # Contiguous: an indexed copy can come out in another memory order, and the mean's summation
        # order with it (a batch would then not score bit for bit as its scalar envs).
        reward = -np.mean(np.ascontiguousarray(err[:, scored] / self.reward_scale_per_state[scored]) ** 2, axis=1)
        info = {"t_s": self.t_s[k], "report": k.copy(), "stage": self.stage[rows, k].copy()}
        if self.config.reveal_truth:
            info["true_state"] = self.x_true[rows, k].copy()
        return reward, info

    def advance(self, rows: NDArray[np.int64]) -> NDArray[np.bool_]:
        """Move ``rows`` to their next report; returns which reached the end (truncation)."""
        self.k[rows] += 1
        return self.k[rows] >= self.n_reports

    def episode_info(self, rows: NDArray[np.int64]) -> dict[str, object]:
        """The truth of the episodes in ``rows`` that just ended (each key with a leading row axis).

        ``true_states (T, N)`` and ``errors (T, N)`` (action minus truth, angles wrapped) of
        the T scored reports, their ``phases (T,)`` (indices into
        `psdse_gym.dynamics.stages.PHASES`) and true network ``stages (T,)``, and the
        ``scenario`` (a list).
        """
        rows = np.asarray(rows)
        t = self.n_reports
        return {
            "true_states": self.x_true[rows, :t].copy(),
            "errors": self.errors[rows].copy(),
            "phases": self.phase[rows, :t].copy(),
            "true_stages": self.true_stage[rows, :t].copy(),
            "scenario": [self.scenarios[r] for r in rows],
        }

    def reset_info(self, rows: Sequence[int]) -> dict[str, object]:
        """What the agent may know at reset: the prior and the operating point.

        The scenario is not in it (it would tell the fault and its clearing in advance); it
        comes with the truth at the episode's end.
        """
        rows = np.asarray(rows)
        return {
            "prior_mean": self.model.prior_mean[rows].copy(),
            "prior_cov": self.model.prior_cov[rows].copy(),
            "load_scale": self.load_scales[rows].copy(),
        }
