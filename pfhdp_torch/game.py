"""The CIRL game ⟨S, {A_H, A_R}, T, {Θ, r}, P0, γ⟩ as tensors (paper, "Preliminaries").

Named dimensions used throughout the library:
``state``, ``action_h``, ``action_r``, ``theta``, ``particle``, ``batch``, ``time``.

A game stores its transition in *sparse successor form*: for every
(state, action_h, action_r) at most ``K`` successor states

    next_state[state, action_h, action_r, k]   (long)
    next_prob [state, action_h, action_r, k]   (probability, rows sum to 1)

A deterministic game has ``K = 1``. A dense transition tensor
T[state, action_h, action_r, state_next] is accepted and converted; the dense form is
available again as :attr:`CIRLGame.transition`. The sparse form is what keeps the
belief-space recursion cheap: a planning step touches only reachable successors.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field, fields

import torch

from . import threads as _threads  # noqa: F401  (applies the library's thread default)
from .devices import canonical_device
from .errors import GameValidationError

__all__ = ["CIRLGame"]


def _fmt_index(names: tuple[str, ...], idx: tuple[int, ...]) -> str:
    return ", ".join(f"{n}={i}" for n, i in zip(names, idx))


def _check_finite(name: str, x: torch.Tensor, dims: tuple[str, ...]) -> None:
    bad = ~torch.isfinite(x)
    if bad.any():
        idx = tuple(int(i) for i in bad.nonzero()[0])
        raise GameValidationError(
            f"{name} must be finite, but {name}[{_fmt_index(dims, idx)}] = {x[idx].item()}"
        )


def _check_distribution(name: str, p: torch.Tensor, dims: tuple[str, ...], over: str) -> None:
    """Entries ≥ 0 and sum to one over the last dimension."""
    _check_finite(name, p, dims + (over,))
    neg = p < 0
    if neg.any():
        idx = tuple(int(i) for i in neg.nonzero()[0])
        raise GameValidationError(
            f"{name} must be non-negative, but {name}[{_fmt_index(dims + (over,), idx)}]"
            f" = {p[idx].item():.6g}"
        )
    tol = 1e-5 if p.dtype == torch.float32 else 1e-9
    sums = p.sum(-1)
    bad = (sums - 1).abs() > tol
    if bad.any():
        idx = tuple(int(i) for i in bad.nonzero()[0])
        where = f" row ({_fmt_index(dims, idx)})" if dims else ""
        raise GameValidationError(
            f"{name} must sum to 1 over {over}, but{where} sums to {sums[idx].item():.6g}"
        )


def _check_successors(ns: torch.Tensor, S: int) -> None:
    """Successor indices: an integer tensor with entries in [0, S)."""
    if ns.is_floating_point() or ns.is_complex() or ns.dtype == torch.bool:
        raise GameValidationError(f"next_state must be an integer tensor, but has dtype {ns.dtype}")
    out = (ns < 0) | (ns >= S)
    if out.any():
        idx = tuple(int(i) for i in out.nonzero()[0])
        dims = ("state", "action_h", "action_r", "k")[: ns.dim()]
        raise GameValidationError(
            f"next_state[{_fmt_index(dims, idx)}] = {int(ns[idx])} is not a state index in "
            f"[0, {S})"
        )


#: the tensor fields of a game (all on one device); the floating ones follow its dtype
_TENSOR_FIELDS = ("reward", "next_state", "next_prob", "terminal", "initial", "prior",
                  "theta_features")
_FLOAT_FIELDS = ("next_prob", "reward", "initial", "prior", "theta_features")
#: the optional tensor fields (``None`` on a game built without them)
_OPTIONAL_TENSORS = ("reward_features", "reward_weights", "action_mask_h")
_OPTIONAL_FLOATS = ("reward_features", "reward_weights")


def _reward_tolerance(reward: torch.Tensor, bound: float) -> float:
    """Round-off allowed between ``reward`` and Σ_k w_k φ_k: a few hundred ulps of the
    scale max(1, max |r|, ``bound``) (``bound`` ≥ max Σ_k |w_k φ_k|), at float32's precision
    or the dtype's if coarser (a float32 game cast to float64 keeps float32's round-off)."""
    scale = max(float(reward.abs().max()), bound, 1.0)
    eps = max(torch.finfo(reward.dtype).eps, torch.finfo(torch.float32).eps)
    return 256 * eps * scale


def _check_reward_features(game: CIRLGame) -> None:
    """Validate the optional reward features: all three fields or none, shapes
    ``[feature, *reward.shape]`` and ``[feature]``, unique names, reward == Σ_k w_k φ_k."""
    phi, names, w = game.reward_features, game.reward_feature_names, game.reward_weights
    given = [k for k, v in (("reward_features", phi), ("reward_feature_names", names),
                            ("reward_weights", w)) if v is not None]
    if not given:
        return
    if len(given) != 3:
        missing = [k for k in ("reward_features", "reward_feature_names", "reward_weights")
                   if k not in given]
        raise GameValidationError(
            f"reward features need reward_features, reward_feature_names and reward_weights "
            f"together, but {', '.join(missing)} is missing")
    r = game.reward
    if not isinstance(phi, torch.Tensor) or not phi.is_floating_point():
        raise GameValidationError("reward_features must be a floating tensor [feature, state, "
                                  "action_h, action_r, theta]")
    if phi.dim() != 5 or tuple(phi.shape[1:]) != tuple(r.shape) or phi.shape[0] < 1:
        raise GameValidationError(
            "reward_features must have shape [feature, state, action_h, action_r, theta] = "
            f"[F ≥ 1, {', '.join(map(str, r.shape))}], but has shape {tuple(phi.shape)}")
    F = phi.shape[0]
    if not isinstance(names, tuple) or not all(isinstance(n, str) for n in names):
        raise GameValidationError(f"reward_feature_names must be a tuple of strings, got "
                                  f"{names!r}")
    if len(names) != F:
        raise GameValidationError(f"reward_feature_names has {len(names)} entries, but "
                                  f"reward_features has {F} features")
    for n in names:
        if not n or n != n.strip() or any(c.isspace() for c in n):
            raise GameValidationError(f"reward feature name {n!r} must be non-empty and hold "
                                      "no spaces")
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise GameValidationError(f"reward feature names must be unique, but {dup} repeat")
    if not isinstance(w, torch.Tensor) or tuple(w.shape) != (F,):
        shape = tuple(w.shape) if isinstance(w, torch.Tensor) else type(w).__name__
        raise GameValidationError(f"reward_weights must be a tensor of shape [feature] = "
                                  f"({F},), got {shape}")
    for k, x in (("reward_features", phi), ("reward_weights", w)):
        if x.device != r.device:
            raise GameValidationError(
                f"every tensor of a game must be on one device, but reward is on {r.device} "
                f"and {k} on {x.device} (use game.to(device))")
        if x.dtype != r.dtype:
            raise GameValidationError(f"{k} must have the game's dtype {r.dtype}, but has "
                                      f"{x.dtype}")
    with torch.no_grad():
        _check_finite("reward_weights", w, ("feature",))
        lo, hi = torch.aminmax(phi.flatten(1), dim=1)  # one pass; NaN or ±inf show here
        bad = ~(torch.isfinite(lo) & torch.isfinite(hi))
        if bool(bad.any()):
            k = int(bad.nonzero()[0])
            _check_finite(f"reward_features[{k}]", phi[k], ("s", "a_h", "a_r", "theta"))
        bound = float((w.abs() * torch.maximum(lo.abs(), hi.abs())).sum())
        total = torch.tensordot(w, phi, dims=1)  # Σ_k w_k φ_k: [S, AH, AR, Θ]
        err = (total - r).abs()
        tol = _reward_tolerance(r, bound)
        if bool((err > tol).any()):
            idx = tuple(int(i) for i in (err > tol).nonzero()[0])
            raise GameValidationError(
                "reward must equal Σ_k reward_weights[k] · reward_features[k], but at "
                f"[{_fmt_index(('s', 'a_h', 'a_r', 'theta'), idx)}] reward = "
                f"{r[idx].item():.9g} and Σ_k w_k φ_k = {total[idx].item():.9g}")


@dataclass(frozen=True, eq=False)
class CIRLGame:
    """A finite CIRL game built from tensors and validated at construction.

    Use :meth:`CIRLGame.from_tensors` (it accepts either a dense transition tensor or a
    deterministic next-state table); the raw constructor takes the sparse form.

    Attributes:
        next_state: ``[state, action_h, action_r, k]`` successor indices (long).
        next_prob: ``[state, action_h, action_r, k]`` successor probabilities.
        reward: r(s, a_H, a_R; θ), ``[state, action_h, action_r, theta]``.
        terminal: ``[state]`` bool; terminal states are absorbing with zero reward.
        initial: P0, ``[state]``.
        prior: prior over θ, ``[theta]``.
        gamma: discount γ ∈ [0, 1] (γ = 1 only with terminal states).
        theta_features: φ(θ), ``[theta, k]`` (one-hot by default).
        name: a label for logs and plots.
        action_h_names / action_r_names / theta_names: optional labels.
        reward_features: optional named reward features φ_k(s, a_H, a_R; θ),
            ``[feature, state, action_h, action_r, theta]`` in the game's dtype, with
        reward_feature_names: their names (a tuple of unique strings, e.g.
            ``("step_cost", "goal_reward")``) and
        reward_weights: their weights w_k, ``[feature]``; the reward is their sum
            r = Σ_k w_k φ_k (checked to round-off). Features carry the sign, weights are
            the magnitudes a user writes: a step cost has φ = −1 per step and w = the
            cost. All three are ``None`` on a game built without features;
            :meth:`with_reward_weights` builds the game of other weights.
        action_mask_h: optional ``[state, action_h]`` bool, True where the human's action
            is offered (``None``: every action everywhere). Every non-terminal state offers
            at least one. The planners give a masked action probability 0 (π_H ∝ mask ·
            exp(β Q), its Q stays finite), value iteration maximises over offered actions,
            simulation never draws one and a recorded one is an error. The robot's actions
            are always all offered (there is no robot mask).
    """

    next_state: torch.Tensor
    next_prob: torch.Tensor
    reward: torch.Tensor
    terminal: torch.Tensor
    initial: torch.Tensor
    prior: torch.Tensor
    gamma: float
    theta_features: torch.Tensor
    name: str = "game"
    action_h_names: tuple[str, ...] | None = None
    action_r_names: tuple[str, ...] | None = None
    theta_names: tuple[str, ...] | None = None
    meta: dict = field(default_factory=dict)
    reward_features: torch.Tensor | None = None
    reward_feature_names: tuple[str, ...] | None = None
    reward_weights: torch.Tensor | None = None
    action_mask_h: torch.Tensor | None = None

    # ------------------------------------------------------------------ builders
    @classmethod
    def from_tensors(
        cls,
        *,
        reward: torch.Tensor | None = None,
        transition: torch.Tensor | None = None,
        next_state: torch.Tensor | None = None,
        next_prob: torch.Tensor | None = None,
        terminal: torch.Tensor | None = None,
        initial: torch.Tensor | None = None,
        prior: torch.Tensor | None = None,
        gamma: float = 0.9,
        theta_features: torch.Tensor | None = None,
        name: str = "game",
        dtype: torch.dtype | None = None,
        device: torch.device | str | None = None,
        reward_features: torch.Tensor | None = None,
        reward_feature_names: tuple[str, ...] | list[str] | None = None,
        reward_weights: torch.Tensor | None = None,
        action_mask_h: torch.Tensor | None = None,
        **labels,
    ) -> CIRLGame:
        """Build and validate a game.

        Args:
            reward: r, ``[state, action_h, action_r, theta]``; may be left out when
                ``reward_features`` and ``reward_weights`` are given (then r = Σ_k w_k φ_k).
            transition: dense T(s' | s, a_H, a_R), ``[state, action_h, action_r, state_next]``.
            next_state: deterministic successor table ``[state, action_h, action_r]``
                (long), or with ``next_prob`` the sparse successor form
                ``[state, action_h, action_r, k]`` (memory O(S·A_H·A_R·K), never O(S²)).
                Exactly one of ``transition`` / ``next_state`` must be given.
            next_prob: ``[state, action_h, action_r, k]`` probabilities of ``next_state``'s
                successors (rows sum to 1; a successor may repeat, its probabilities add).
            terminal: ``[state]`` bool mask of absorbing zero-reward states.
            initial: P0 ``[state]``; defaults to state 0 with probability 1.
            prior: ``[theta]``; defaults to uniform.
            gamma: discount γ.
            theta_features: φ ``[theta, k]``; defaults to the identity (one-hot).
            dtype: floating dtype of the game (default: the reward's, or torch's default).
            device: where every tensor of the game lives (default: the reward's device);
                the tensors given are moved there.
            reward_features: φ, ``[feature, state, action_h, action_r, theta]``, with
            reward_feature_names: one unique name per feature and
            reward_weights: w ``[feature]``: the reward as named weighted features
                (r = Σ_k w_k φ_k, checked; see :meth:`with_reward_weights`).
            action_mask_h: ``[state, action_h]`` bool, True = the human's action is offered
                there (default: every action everywhere).
        """
        if reward is None:
            if reward_features is None or reward_weights is None:
                raise GameValidationError("give reward=, or reward_features= with "
                                          "reward_weights= (then reward = Σ_k w_k φ_k)")
            phi = torch.as_tensor(reward_features, device=device)
            if not phi.is_floating_point():
                phi = phi.to(torch.get_default_dtype())
            w = torch.as_tensor(reward_weights, device=phi.device).to(phi.dtype)
            if phi.dim() != 5 or w.dim() != 1 or w.shape[0] != phi.shape[0]:
                raise GameValidationError(
                    "reward_features must have shape [feature, state, action_h, action_r, "
                    f"theta] and reward_weights [feature], got {tuple(phi.shape)} and "
                    f"{tuple(w.shape)}")
            reward = torch.tensordot(w, phi, dims=1)
        reward = torch.as_tensor(reward, device=device)
        device = reward.device
        if not reward.is_floating_point():
            reward = reward.to(torch.get_default_dtype())
        if dtype is not None:
            reward = reward.to(dtype)
        dtype = reward.dtype
        if reward.dim() != 4:
            raise GameValidationError(
                "reward must have shape [state, action_h, action_r, theta], "
                f"but has {reward.dim()} dimensions (shape {tuple(reward.shape)})"
            )
        S, AH, AR, TH = reward.shape
        if (transition is None) == (next_state is None):
            raise GameValidationError("give exactly one of transition= or next_state=")
        if next_prob is not None and next_state is None:
            raise GameValidationError("next_prob= needs next_state= (the sparse form)")
        if next_state is not None:
            ns = torch.as_tensor(next_state, device=device)
            if ns.is_floating_point() or ns.dtype == torch.bool:
                raise GameValidationError(
                    f"next_state must be an integer tensor, but has dtype {ns.dtype}"
                )
            if next_prob is None:
                if tuple(ns.shape) != (S, AH, AR):
                    raise GameValidationError(
                        "next_state must have shape [state, action_h, action_r] = "
                        f"{(S, AH, AR)}, but has shape {tuple(ns.shape)} (a sparse "
                        "[state, action_h, action_r, k] table needs next_prob=)"
                    )
                _check_successors(ns, S)
                ns = ns.unsqueeze(-1)
                prob = torch.ones(S, AH, AR, 1, dtype=dtype, device=device)
            else:
                prob = torch.as_tensor(next_prob, device=device).to(dtype)
                if ns.dim() != 4 or tuple(ns.shape[:3]) != (S, AH, AR):
                    raise GameValidationError(
                        "with next_prob, next_state must have shape [state, action_h, "
                        f"action_r, k] with leading {(S, AH, AR)}, but has shape "
                        f"{tuple(ns.shape)}"
                    )
                if prob.shape != ns.shape:
                    raise GameValidationError(
                        f"next_prob must have the shape of next_state {tuple(ns.shape)}, "
                        f"but has shape {tuple(prob.shape)}"
                    )
                _check_successors(ns, S)
            nxt = ns.long()
        else:
            T = torch.as_tensor(transition, device=device).to(dtype)
            if tuple(T.shape) != (S, AH, AR, S):
                raise GameValidationError(
                    "transition must have shape [state, action_h, action_r, state_next] = "
                    f"{(S, AH, AR, S)}, but has shape {tuple(T.shape)}"
                )
            _check_distribution("transition", T, ("s", "a_h", "a_r"), "state_next")
            K = max(int((T > 0).sum(-1).max()), 1)
            prob, nxt = T.topk(K, dim=-1)
            nxt = torch.where(prob > 0, nxt, torch.zeros_like(nxt))
        terminal = (torch.zeros(S, dtype=torch.bool, device=device) if terminal is None
                    else torch.as_tensor(terminal, device=device))
        if initial is None:
            initial = torch.zeros(S, dtype=dtype, device=device)
            initial[0] = 1
        if prior is None:
            prior = torch.full((TH,), 1.0 / TH, dtype=dtype, device=device)
        if theta_features is None:
            theta_features = torch.eye(TH, dtype=dtype, device=device)
        features = {}
        if reward_features is not None:
            features["reward_features"] = torch.as_tensor(reward_features,
                                                          device=device).to(dtype)
        if reward_weights is not None:
            features["reward_weights"] = torch.as_tensor(reward_weights,
                                                         device=device).to(dtype)
        if reward_feature_names is not None:
            if isinstance(reward_feature_names, str):
                raise GameValidationError("reward_feature_names must be a sequence of names, "
                                          f"got the string {reward_feature_names!r}")
            features["reward_feature_names"] = tuple(reward_feature_names)
        if action_mask_h is not None:
            features["action_mask_h"] = torch.as_tensor(action_mask_h, device=device)
        return cls(
            next_state=nxt,
            next_prob=prob,
            reward=reward,
            terminal=terminal,
            initial=torch.as_tensor(initial, device=device).to(dtype),
            prior=torch.as_tensor(prior, device=device).to(dtype),
            gamma=float(gamma),
            theta_features=torch.as_tensor(theta_features, device=device).to(dtype),
            name=name,
            **features,
            **labels,
        )

    # ---------------------------------------------------------------- validation
    def __post_init__(self) -> None:
        r = self.reward
        if r.dim() != 4:
            raise GameValidationError(
                f"reward must have shape [state, action_h, action_r, theta], got {tuple(r.shape)}"
            )
        S, AH, AR, TH = r.shape
        if min(S, AH, AR, TH) < 1:
            raise GameValidationError(
                f"every dimension of reward must be ≥ 1, got shape {tuple(r.shape)}"
            )
        for k in _TENSOR_FIELDS[1:]:
            if getattr(self, k).device != r.device:
                raise GameValidationError(
                    f"every tensor of a game must be on one device, but reward is on "
                    f"{r.device} and {k} on {getattr(self, k).device} (use game.to(device))"
                )
        _check_finite("reward", r, ("s", "a_h", "a_r", "theta"))
        shape_ok = self.next_state.shape[:3] == (S, AH, AR)
        if not shape_ok or self.next_prob.shape != self.next_state.shape:
            raise GameValidationError(
                "next_state and next_prob must both have shape [state, action_h, action_r, k] "
                f"with leading {(S, AH, AR)}, got {tuple(self.next_state.shape)} and "
                f"{tuple(self.next_prob.shape)}"
            )
        _check_successors(self.next_state, S)
        if self.next_state.dtype != torch.long:
            object.__setattr__(self, "next_state", self.next_state.long())
        _check_distribution("next_prob", self.next_prob, ("s", "a_h", "a_r"), "k")
        term = self.terminal
        if term.dtype != torch.bool:
            if term.is_floating_point() and not torch.isin(term, term.new_tensor([0.0, 1.0])).all():
                raise GameValidationError("terminal must be a boolean mask over states")
            object.__setattr__(self, "terminal", term.bool())
            term = self.terminal
        if tuple(term.shape) != (S,):
            raise GameValidationError(
                f"terminal must have shape [state] = ({S},), got {tuple(term.shape)}"
            )
        if tuple(self.initial.shape) != (S,):
            raise GameValidationError(
                f"initial must have shape [state] = ({S},), got {tuple(self.initial.shape)}"
            )
        _check_distribution("initial", self.initial, (), "state")
        if tuple(self.prior.shape) != (TH,):
            raise GameValidationError(
                f"prior must have shape [theta] = ({TH},), got {tuple(self.prior.shape)}"
            )
        _check_distribution("prior", self.prior, (), "theta")
        if self.theta_features.dim() != 2 or self.theta_features.shape[0] != TH:
            raise GameValidationError(
                f"theta_features must have shape [theta, k] with theta = {TH}, "
                f"got {tuple(self.theta_features.shape)}"
            )
        _check_finite("theta_features", self.theta_features, ("theta", "k"))
        g = self.gamma
        if not (0.0 <= g <= 1.0):
            raise GameValidationError(f"gamma must lie in [0, 1], got {g}")
        if g == 1.0 and not bool(term.any()):
            raise GameValidationError(
                "gamma = 1 needs terminal states (otherwise values are unbounded); "
                "pass terminal= or use gamma < 1"
            )
        for attr, n in (("action_h_names", AH), ("action_r_names", AR), ("theta_names", TH)):
            names = getattr(self, attr)
            if names is not None and len(names) != n:
                raise GameValidationError(f"{attr} has {len(names)} entries, expected {n}")
        _check_reward_features(self)
        self._check_action_mask()

    def _check_action_mask(self) -> None:
        m = self.action_mask_h
        if m is None:
            return
        S, AH = self.num_states, self.num_actions_h
        if not isinstance(m, torch.Tensor):
            raise GameValidationError(f"action_mask_h must be a bool tensor [state, action_h], "
                                      f"got {type(m).__name__}")
        if m.device != self.device:
            raise GameValidationError(
                f"every tensor of a game must be on one device, but reward is on "
                f"{self.device} and action_mask_h on {m.device} (use game.to(device))")
        if m.dtype != torch.bool:
            if m.is_floating_point() or m.is_complex() or not bool(
                    torch.isin(m, m.new_tensor([0, 1])).all()):
                raise GameValidationError("action_mask_h must be a boolean mask [state, "
                                          "action_h] (True = offered)")
            object.__setattr__(self, "action_mask_h", m.bool())
            m = self.action_mask_h
        if tuple(m.shape) != (S, AH):
            raise GameValidationError(f"action_mask_h must have shape [state, action_h] = "
                                      f"({S}, {AH}), got {tuple(m.shape)}")
        empty = ~m.any(1) & ~self.terminal
        if bool(empty.any()):
            s = int(empty.nonzero()[0])
            raise GameValidationError(f"action_mask_h offers no action at non-terminal state "
                                      f"{s}; every non-terminal state needs one")

    def offered_h(self, state: torch.Tensor, action_h: torch.Tensor) -> torch.Tensor:
        """Whether the human's action is offered at (state, action_h) (``[*batch]`` long →
        ``[*batch]`` bool; all True without a mask)."""
        if self.action_mask_h is None:
            return torch.ones(torch.broadcast_shapes(state.shape, action_h.shape),
                              dtype=torch.bool, device=self.device)
        return self.action_mask_h[state, action_h]

    # --------------------------------------------------------------- properties
    @property
    def num_states(self) -> int:
        return self.reward.shape[0]

    @property
    def num_actions_h(self) -> int:
        return self.reward.shape[1]

    @property
    def num_actions_r(self) -> int:
        return self.reward.shape[2]

    @property
    def num_thetas(self) -> int:
        return self.reward.shape[3]

    @property
    def dtype(self) -> torch.dtype:
        return self.reward.dtype

    @property
    def device(self) -> torch.device:
        """The device of every tensor of the game (and of everything built on it)."""
        return self.reward.device

    @property
    def transitions_ignore_robot(self) -> bool:
        """Whether T(s' | s, a_H, a_R) is the same for every a_R (e.g. an observer game,
        whose robot only guesses θ): a trace may then leave a_R out and have it replayed,
        and the planner's recursion may expand one a_R (``robot_inert``)."""
        ns, p = self.next_state, self.next_prob
        return bool((ns == ns[:, :, :1]).all() and (p == p[:, :, :1]).all())

    @property
    def is_deterministic(self) -> bool:
        return self.next_state.shape[-1] == 1

    def reward_weight(self, name: str) -> float:
        """The weight w_k of the reward feature ``name`` (a float).

        Raises:
            ValueError: the game has no reward features, or none of that name (the
                message lists the game's names).
        """
        return float(self.reward_weights[self._feature_index(name)])

    def _feature_index(self, name: str) -> int:
        names = self.reward_feature_names
        if names is None:
            raise ValueError(
                f"game {self.name!r} has no named reward features (built without "
                "reward_features=); its reward is a plain tensor")
        if name not in names:
            raise ValueError(f"game {self.name!r} has no reward feature {name!r}; its features "
                             f"are {', '.join(names)}")
        return names.index(name)

    def with_reward_weights(self, weights: Mapping[str, float | torch.Tensor]) -> CIRLGame:
        """The game whose reward is Σ_k w_k φ_k with the named weights replaced.

        Args:
            weights: ``{feature name: weight}``; a weight is a number or a 0-d tensor
                (one that requires grad makes the new reward differentiable in it:
                ∂r/∂w_k = φ_k). Features not named keep their weights.
        Returns:
            A new game with ``reward`` = Σ_k w_k φ_k ``[state, action_h, action_r, theta]``
            and ``reward_weights`` = w ``[feature]``; transitions, prior, labels and
            ``meta`` are shared with this game.
        Raises:
            ValueError: the game has no reward features, an unknown name (the message
                lists the game's names), or a weight that is not a finite scalar.
        """
        if not isinstance(weights, Mapping):
            raise ValueError(f"with_reward_weights takes a mapping {{feature name: weight}}, "
                             f"got {type(weights).__name__}")
        index = {name: self._feature_index(name) for name in weights}
        cols = list(self.reward_weights.unbind(0))
        for name, v in weights.items():
            if isinstance(v, bool) or not isinstance(v, (int, float, torch.Tensor)):
                raise ValueError(f"the weight of reward feature {name!r} must be a number or a "
                                 f"0-d tensor, got {v!r}")
            t = torch.as_tensor(v, dtype=self.dtype, device=self.device)
            if t.dim() != 0:
                raise ValueError(f"the weight of reward feature {name!r} must be a scalar, got "
                                 f"shape {tuple(t.shape)}")
            if not bool(torch.isfinite(t.detach())):
                raise ValueError(f"the weight of reward feature {name!r} must be finite, got "
                                 f"{t.item()}")
            cols[index[name]] = t
        w = torch.stack(cols)  # [feature]
        reward = torch.tensordot(w, self.reward_features, dims=1)  # Σ_k w_k φ_k
        # r is Σ w φ by construction and every other field is this game's (validated)
        game = object.__new__(CIRLGame)
        for f in fields(CIRLGame):
            object.__setattr__(game, f.name, getattr(self, f.name))
        object.__setattr__(game, "reward", reward)
        object.__setattr__(game, "reward_weights", w)
        return game

    def transition_prob(
        self, state: torch.Tensor, action_h: torch.Tensor, action_r: torch.Tensor,
        state_next: torch.Tensor,
    ) -> torch.Tensor:
        """T(s' | s, a_H, a_R) at a batch of quadruples, from the sparse form.

        Args:
            state, action_h, action_r, state_next: ``[*batch]`` long (in range).
        Returns:
            ``[*batch]`` probabilities (repeated successors add up).
        """
        nxt = self.next_state[state, action_h, action_r]  # [*batch, k]
        prob = self.next_prob[state, action_h, action_r]  # [*batch, k]
        return (prob * (nxt == state_next.unsqueeze(-1))).sum(-1)

    def successors(self, state: int, action_h: int, action_r: int) -> list[int]:
        """The states reachable with positive probability from one (s, a_H, a_R), sorted."""
        nxt = self.next_state[state, action_h, action_r]
        prob = self.next_prob[state, action_h, action_r]
        return sorted(set(nxt[prob > 0].tolist()))

    @property
    def transition(self) -> torch.Tensor:
        """Dense T(s' | s, a_H, a_R), ``[state, action_h, action_r, state_next]``.

        O(S² · A_H · A_R) memory: for small games and tests only; the library itself
        works on the sparse form (:meth:`transition_prob`, :meth:`successors`)."""
        S, AH, AR, _ = self.reward.shape
        T = torch.zeros(S, AH, AR, S, dtype=self.dtype, device=self.device)
        return T.scatter_add_(-1, self.next_state, self.next_prob)

    def to(self, *args, dtype: torch.dtype | None = None,
           device: torch.device | str | None = None) -> CIRLGame:
        """The same game on another device and/or with floating tensors cast to ``dtype``,
        as ``Tensor.to``: ``game.to(torch.float64)``, ``game.to("cuda")``,
        ``game.to(device=…, dtype=…)``.

        A move to another device copies every tensor exactly. A cast renormalises the
        distributions (next_prob, initial, prior) at the new precision (round-off only).
        Returns ``self`` when neither the device nor the dtype is given.
        """
        for a in args:
            if isinstance(a, torch.dtype):
                dtype = a
            else:
                device = a
        moved = {k: getattr(self, k) for k in _TENSOR_FIELDS + _OPTIONAL_TENSORS
                 if getattr(self, k) is not None}
        if device is not None:
            device = canonical_device(device)
            if device == self.device and dtype is None:
                return self
            moved = {k: v.to(device) for k, v in moved.items()}
        elif dtype is None:
            return self
        if dtype is not None:
            for k in _FLOAT_FIELDS + _OPTIONAL_FLOATS:
                if k in moved:  # (the bool action_mask_h keeps its dtype)
                    moved[k] = moved[k].to(dtype)
            # rows valid at the old precision are renormalised at the new one
            for k in ("next_prob", "initial", "prior"):
                moved[k] = moved[k] / moved[k].sum(-1, keepdim=True)
        return CIRLGame(
            gamma=self.gamma,
            name=self.name,
            action_h_names=self.action_h_names,
            action_r_names=self.action_r_names,
            theta_names=self.theta_names,
            meta=dict(self.meta),
            reward_feature_names=self.reward_feature_names,
            **moved,
        )

    def cpu(self) -> CIRLGame:
        """The game on the CPU (``self`` when it is there already)."""
        return self.to("cpu")

    def step(
        self, state: torch.Tensor, action_h: torch.Tensor, action_r: torch.Tensor,
        uniform: torch.Tensor | None,
    ) -> torch.Tensor:
        """Sample s' ~ T(· | s, a_H, a_R) by inverse CDF.

        Args:
            state, action_h, action_r: ``[*batch]`` long.
            uniform: ``[*batch]`` draws from U[0, 1) (unused, and may be ``None``, when the
                game is deterministic).
        Returns:
            ``[*batch]`` next states.
        """
        nxt = self.next_state[state, action_h, action_r]  # [*batch, k]
        if nxt.shape[-1] == 1:
            return nxt[..., 0]
        if uniform is None:
            raise ValueError("a stochastic game needs uniform draws to sample s'")
        cdf = self.next_prob[state, action_h, action_r].cumsum(-1)  # [*batch, k]
        k = (cdf <= uniform.unsqueeze(-1)).sum(-1).clamp(max=nxt.shape[-1] - 1)
        return nxt.gather(-1, k.unsqueeze(-1)).squeeze(-1)

    def __repr__(self) -> str:
        S, AH, AR, TH = self.reward.shape
        return (
            f"CIRLGame(name={self.name!r}, states={S}, actions_h={AH}, actions_r={AR}, "
            f"thetas={TH}, gamma={self.gamma}, successors={self.next_state.shape[-1]})"
        )
