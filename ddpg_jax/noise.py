"""Exploration noise processes as pure functions over an explicit state.

Every process has the same three functions, bundled in a :class:`NoiseProcess`:

* ``init(key, hp) -> NoiseState``: the state at the start of training;
* ``reset(state, key, hp) -> NoiseState``: called at every episode start;
* ``sample(state, key, hp, action, low, high) -> (noisy_action, NoiseState)``: one step.

All parameters come from :class:`ddpg_jax.config.HParams`, so each can differ across
a vmapped population. Actions are clipped to ``[low, high]`` after the noise is added.
One state describes one environment; vmap it over ``num_envs``.
"""

from __future__ import annotations

from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp

from ddpg_jax.config import HParams


class NoiseState(NamedTuple):
    """Everything any process needs; a process leaves the fields it does not use alone."""

    ou: jax.Array  # [A] Ornstein-Uhlenbeck state x
    steps: jax.Array  # () the agent's env steps since training began, summed over its envs (drives the OU sigma decay)
    episode_noise: jax.Array  # [T, A] this episode's coloured-noise sequence
    episode_step: jax.Array  # () index into episode_noise


class NoiseProcess(NamedTuple):
    init: Callable
    reset: Callable
    sample: Callable


def ou_sigma(hp: HParams, steps: jax.Array) -> jax.Array:
    """The report's linear decay: max_sigma -> min_sigma over decay_period steps, then flat."""
    frac = jnp.minimum(1.0, steps / hp.ou_decay_period)
    return hp.ou_max_sigma - (hp.ou_max_sigma - hp.ou_min_sigma) * frac


def coloured_noise(key: jax.Array, beta: jax.Array, length: int, action_dim: int) -> jax.Array:
    """Unit-variance Gaussian noise with power spectral density ~ 1/f^beta, shape [length, A].

    The spectral-synthesis method of Timmer & Koenig (1995), as in the ``colorednoise``
    package that Eberhard et al. (ICLR 2023) use: random Fourier coefficients scaled by
    f^(-beta/2), inverse FFT, normalised by the theoretical std. ``beta`` may be traced.
    """
    freqs = jnp.fft.rfftfreq(length)  # [F], F = length // 2 + 1
    freqs = freqs.at[0].set(1.0 / length)  # the lowest frequency stands in for f = 0
    scale = freqs ** (-beta / 2.0)
    k_re, k_im = jax.random.split(key)
    shape = (action_dim, freqs.shape[0])
    re = jax.random.normal(k_re, shape) * scale
    im = jax.random.normal(k_im, shape) * scale
    # Real signal: the f=0 term (and the Nyquist term for even length) has no imaginary part.
    im = im.at[:, 0].set(0.0)
    re = re.at[:, 0].multiply(jnp.sqrt(2.0))
    if length % 2 == 0:
        im = im.at[:, -1].set(0.0)
        re = re.at[:, -1].multiply(jnp.sqrt(2.0))
    # Std of the synthesised signal, so that the output has unit variance.
    w = scale.at[-1].multiply(0.5 if length % 2 == 0 else 1.0)
    sigma = 2.0 * jnp.sqrt(jnp.sum(w[1:] ** 2)) / length
    signal = jnp.fft.irfft(re + 1j * im, n=length, axis=-1) / sigma
    return signal.T.astype(jnp.float32)


def make_noise(kind: str, action_dim: int, episode_length: int, num_envs: int = 1) -> NoiseProcess:
    """The noise process ``kind`` (one of ``config.NOISE_KINDS``) for actions of ``action_dim``.

    ``num_envs`` is how many environments the agent steps together: each sample advances
    the sigma schedule by that many steps, so that ``ou_decay_period`` counts env steps
    summed over the agent's envs, as ``total_steps`` does.
    """
    coloured_len = episode_length if kind == "coloured" else 1

    def init(key: jax.Array, hp: HParams) -> NoiseState:
        state = NoiseState(
            ou=jnp.zeros((action_dim,), jnp.float32),
            steps=jnp.zeros((), jnp.float32),
            episode_noise=jnp.zeros((coloured_len, action_dim), jnp.float32),
            episode_step=jnp.zeros((), jnp.int32),
        )
        return reset(state, key, hp)

    def reset(state: NoiseState, key: jax.Array, hp: HParams) -> NoiseState:
        ou = jnp.full((action_dim,), hp.ou_mu, jnp.float32)  # the report's OUNoise starts at mu
        episode_noise = state.episode_noise
        if kind == "coloured":
            episode_noise = coloured_noise(key, hp.colour_beta, episode_length, action_dim)
        return state._replace(ou=ou, episode_noise=episode_noise, episode_step=jnp.zeros((), jnp.int32))

    def sample(state: NoiseState, key: jax.Array, hp: HParams, action, low, high):
        if kind == "ou":
            sigma = ou_sigma(hp, state.steps)
            ou = state.ou + hp.ou_theta * (hp.ou_mu - state.ou) + sigma * jax.random.normal(key, (action_dim,))
            noisy = action + ou
            state = state._replace(ou=ou)
        elif kind == "gaussian":
            noisy = action + hp.gaussian_sigma * jax.random.normal(key, (action_dim,))
        elif kind == "epsilon":
            k_coin, k_act = jax.random.split(key)
            random_action = jax.random.uniform(k_act, (action_dim,), minval=low, maxval=high)
            noisy = jnp.where(jax.random.uniform(k_coin) < hp.epsilon, random_action, action)
        elif kind == "coloured":
            noisy = action + hp.gaussian_sigma * state.episode_noise[state.episode_step % episode_length]
        elif kind == "none":
            noisy = action
        else:
            raise ValueError(f"unknown noise kind {kind!r}")
        state = state._replace(steps=state.steps + num_envs, episode_step=state.episode_step + 1)
        return jnp.clip(noisy, low, high), state

    return NoiseProcess(init=init, reset=reset, sample=sample)
