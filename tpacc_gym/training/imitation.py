"""A PPO policy that starts as a clone of a teacher law (behaviour cloning), before PPO trains it
on the env's reward.

Why: from a random start, PPO on the fleet env drives the road into a standstill before it learns
anything (docs/training.md, "Why the fleet runs start as a clone"). Cloning TPACC gives the policy
a car-following law to start from; PPO then changes the network freely (unlike a residual policy,
whose action is TPACC's plus a bounded correction for ever). A cloned agent starts as TPACC all
the same, so its rows say `clone` and the board reports how far training moved it.

1. `collect`: drive the env with the teacher plus Gaussian action noise (the states a slightly
   imperfect driver visits, not only the teacher's own), label every slotted AV's observation
   with the teacher's action.
2. `fit_actor`: regress the policy's mean action on those labels (mean squared error, Adam).
3. `frozen_actor`: while it holds, the actor's parameters get no gradient, so PPO's first
   updates train the value function only, from rollouts of the cloned policy (a critic that
   starts random would otherwise push the actor off the clone in the first updates).
"""

from __future__ import annotations

import contextlib

import numpy as np

CLONE_SAMPLES = 200_000        # labelled observations
CLONE_NOISE = 0.1              # sd of the action noise while collecting, action units (0.3 m/s²)
CLONE_EPOCHS = 30
CLONE_BATCH = 1024
CLONE_LR = 1e-3


def collect(env, teacher, samples: int = CLONE_SAMPLES, noise: float = CLONE_NOISE,
            seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """(observations (N, F) float32, teacher actions (N, 1) float32) of the slotted AVs of an
    SB3 VecEnv driven by teacher + N(0, noise²) (clipped to [-1, 1]); the fleet env's AVs
    outside the slots are driven by the noisy teacher too."""
    rng = np.random.default_rng(seed)

    class Noisy:
        observation_space = getattr(teacher, "observation_space", None)
        action_space = getattr(teacher, "action_space", None)

        @staticmethod
        def predict(obs, state=None, episode_start=None, deterministic=True):
            a, _ = teacher.predict(obs)
            a = np.asarray(a, np.float64).reshape(-1, 1)
            return np.clip(a + noise * rng.standard_normal(a.shape), -1, 1), state

    base = env.unwrapped
    if hasattr(base, "driver"):
        base.driver = Noisy()
    xs, ys, n = [], [], 0
    obs = env.reset()
    held = np.ones(env.num_envs, bool)
    while n < samples:
        label, _ = teacher.predict(obs)
        label = np.asarray(label, np.float32).reshape(-1, 1)
        xs.append(obs[held])
        ys.append(label[held])
        n += int(held.sum())
        act = np.clip(label + noise * rng.standard_normal(label.shape), -1, 1)
        obs, _, _, infos = env.step(act)
        held = np.array([not info.get("vacant", False) for info in infos])
    return np.concatenate(xs)[:samples], np.concatenate(ys)[:samples]


def fit_actor(policy, obs: np.ndarray, actions: np.ndarray, epochs: int = CLONE_EPOCHS,
              batch: int = CLONE_BATCH, lr: float = CLONE_LR, seed: int = 0) -> float:
    """Fit an SB3 ActorCriticPolicy's mean action to `actions` (MSE); returns the final mean
    squared error over all samples (action units²)."""
    import torch

    params = actor_parameters(policy)
    opt = torch.optim.Adam(params, lr=lr)
    x = torch.as_tensor(obs, dtype=torch.float32)
    y = torch.as_tensor(actions, dtype=torch.float32)
    gen = torch.Generator().manual_seed(seed)
    for _ in range(epochs):
        order = torch.randperm(x.shape[0], generator=gen)
        for k in range(0, x.shape[0], batch):
            idx = order[k:k + batch]
            loss = torch.mean((_mean_action(policy, x[idx]) - y[idx]) ** 2)
            opt.zero_grad()
            loss.backward()
            opt.step()
    with torch.no_grad():
        return float(torch.mean((_mean_action(policy, x) - y) ** 2))


def _mean_action(policy, x):
    features = policy.extract_features(x, policy.pi_features_extractor)
    latent_pi = policy.mlp_extractor.forward_actor(features)
    return policy.action_net(latent_pi)


def actor_parameters(policy) -> list:
    """The parameters of the actor's path (features, policy MLP, action head; not log_std)."""
    params = list(policy.mlp_extractor.policy_net.parameters()) + list(
        policy.action_net.parameters())
    if not policy.share_features_extractor:
        params += list(policy.pi_features_extractor.parameters())
    return params


@contextlib.contextmanager
def frozen_actor(policy):
    """While inside, the actor (and log_std) get no gradient: PPO trains the critic only."""
    params = actor_parameters(policy) + [policy.log_std]
    for p in params:
        p.requires_grad_(False)
    try:
        yield
    finally:
        for p in params:
            p.requires_grad_(True)
