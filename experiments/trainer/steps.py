"""The jitted training chunk (a ``lax.scan`` over ``steps_per_call`` steps) and the
batched evaluation function."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import optax

from experiments.configs.base import Config
from pfnn_jax.base import compile_options
from pfnn_jax.models import baselines, network


def make_functions(cfg: Config, optimizer, norm, gating_idx=None, noise_scale=None, layout=None,
                   contact_joints=None):
    """The jitted training chunk and evaluation. ``noise_scale`` (x_dim,): std of the
    Gaussian noise added to the normalised inputs in training (``pose_noise_scale``).
    ``layout``: the data's X / Y layout, which ``train.unroll`` > 1 needs (the pose
    columns fed back); its chunk's batches are then (steps, batch, unroll, ...) windows.
    ``contact_joints``: the rig's 4 contact joints in Y's contact order
    (``Rig.contact_joints``), which ``loss.foot_contact`` > 0 or ``loss.foot_position`` > 0
    needs with the layout (:func:`foot_contact_term`, :func:`foot_position_term`).

    ``chunk(params, opt_state, ema, xs, ys, ps, steps, key)`` carries ``ema``, the moving
    average of the weights (``train.ema`` > 0: after each step ``ema = d ema + (1 - d)
    params``; ``()`` and untouched when ``train.ema`` is 0)."""
    xm, xs, ym, ys = (jnp.asarray(norm[k]) for k in ("Xmean", "Xstd", "Ymean", "Ystd"))
    m = cfg.model
    noisy = noise_scale is not None and bool(np.any(np.asarray(noise_scale) > 0))
    nscale = jnp.asarray(noise_scale, jnp.float32) if noisy else None
    pose_cols = None
    if cfg.train.unroll > 1:
        if layout is None:
            raise ValueError("make_functions: train.unroll > 1 needs the layout")
        pose_cols = (layout.x_joint_pos, layout.y_joint_pos, 6 * layout.n_joints)  # pos, then vel

    foot_w, foot_pos_w = float(cfg.loss.foot_contact), float(cfg.loss.foot_position)
    if (foot_w or foot_pos_w) and (layout is None or contact_joints is None):
        raise ValueError("make_functions: loss.foot_contact or loss.foot_position > 0 needs the layout "
                         "and the contact joints")
    foot_cols = foot_columns(layout, contact_joints) if foot_w else None
    foot_pos_cols = foot_position_columns(layout, contact_joints) if foot_pos_w else None

    def mse_fn(params, x, ph, y, key):
        pred = baselines.forward(m.kind, params, x, ph, dropout_key=key, keep_prob=m.keep_prob,
                                 dropout_rng=m.dropout_rng,
                                 interpolation=m.interpolation, formulation=m.formulation,
                                 gating_idx=gating_idx)
        mse = jnp.mean((pred - y) ** 2)
        if not (foot_w or foot_pos_w):  # Holden's objective, traced exactly as before the terms existed
            return mse, mse
        pred_cm, y_cm, loss = pred * ys + ym, y * ys + ym, mse
        if foot_w:
            loss = loss + foot_w * foot_contact_term(pred_cm, y_cm, *foot_cols)
        if foot_pos_w:
            loss = loss + foot_pos_w * foot_position_term(pred_cm, y_cm, *foot_pos_cols)
        return loss, mse

    L = int(cfg.train.unroll)

    def closed_loop(params, x, ph):
        """(B, L, x_dim) normalised inputs: frame 0's the data's, each later frame's pose
        block the network's own prediction for the frame before (no dropout, no gradient)."""
        lay_x0, lay_y0, n = pose_cols
        frames = [x[:, 0]]
        for k in range(1, L):
            pred = baselines.forward(m.kind, params, frames[-1], ph[:, k - 1],
                                     interpolation=m.interpolation, formulation=m.formulation,
                                     gating_idx=gating_idx)
            pose = pred[:, lay_y0:lay_y0 + n] * ys[lay_y0:lay_y0 + n] + ym[lay_y0:lay_y0 + n]
            pose = (jax.lax.stop_gradient(pose) - xm[lay_x0:lay_x0 + n]) / xs[lay_x0:lay_x0 + n]
            frames.append(x[:, k].at[:, lay_x0:lay_x0 + n].set(pose))
        return jnp.stack(frames, 1)

    def loss_fn(params, x, ph, y, key):  # Holden's loss: the MSE and his L1 term
        data_loss, mse = mse_fn(params, x, ph, y, key)
        return data_loss + network.l1_regulariser(params, cfg.loss.l1_gamma), mse

    decay = float(cfg.train.ema)

    def average(ema, params):
        if not decay:
            return ema
        return jax.tree_util.tree_map(lambda e, p: decay * e + (1.0 - decay) * p, ema, params)

    def chunk(params, opt_state, ema, xs_, ys_, ps_, steps, base_key):
        def body(carry, inp):
            params, opt_state, ema = carry
            x, y, ph, step = inp
            x = (x - xm) / xs
            y = (y - ym) / ys
            key = jax.random.fold_in(base_key, step)
            if noisy:  # its own stream: the dropout keys stay those of a run without noise
                nkey = jax.random.fold_in(jax.random.fold_in(base_key, 0x6E6F6973), step)
                x = x + nscale * jax.random.normal(nkey, x.shape, x.dtype)
            if L > 1:  # (B, L, ...) windows: the closed loop's inputs, then one batch of B L rows
                x = closed_loop(params, x, ph)
                x, y, ph = x.reshape(-1, x.shape[-1]), y.reshape(-1, y.shape[-1]), ph.reshape(-1)
            if hasattr(optimizer, "apply"):
                # pfnn_jax.models.native.adam: the L1 term's gradient and value, the update and
                # its application in one pass a weight array
                (data_loss, mse), grads = jax.value_and_grad(mse_fn, has_aux=True)(params, x, ph, y, key)
                l1 = network.l1_gradients(params, cfg.loss.l1_gamma)  # all 0 without L1: skipped
                params_, opt_state, sums = optimizer.apply(grads, opt_state, params, l1=l1, abs_sums=True)
                loss = data_loss + network.l1_regulariser(params, cfg.loss.l1_gamma, abs_sums=sums)
                return (params_, opt_state, average(ema, params_)), (loss, mse)
            (loss, mse), grads = jax.value_and_grad(loss_fn, has_aux=True)(params, x, ph, y, key)
            updates, opt_state = optimizer.update(grads, opt_state, params)
            params = optax.apply_updates(params, updates)
            return (params, opt_state, average(ema, params)), (loss, mse)

        (params, opt_state, ema), (loss, mse) = jax.lax.scan(body, (params, opt_state, ema),
                                                             (xs_, ys_, ps_, steps))
        return params, opt_state, ema, loss, mse

    chunk_fn = jax.jit(chunk, donate_argnums=(0, 1, 2), compiler_options=compile_options.TRAIN)

    @jax.jit
    def eval_fn(params, x, ph, y):
        pred = baselines.forward(m.kind, params, (x - xm) / xs, ph, interpolation=m.interpolation,
                                 gating_idx=gating_idx)
        return jnp.sum(jnp.mean(((pred - (y - ym) / ys)) ** 2, axis=-1))

    return chunk_fn, eval_fn


def foot_columns(layout, contact_joints):
    """Y's columns for :func:`foot_contact_term`: the 4 contact labels (4,) and each
    contact joint's velocity (4, 3)."""
    joints = np.asarray(contact_joints, int)
    if joints.shape != (layout.y_contacts,):
        raise ValueError(f"contact_joints: {layout.y_contacts} joints (left heel, left toe, right heel, "
                         f"right toe), got {tuple(contact_joints)}")
    contacts = layout.y_blocks()["contacts"][0] + np.arange(layout.y_contacts)
    vel = layout.y_joint_vel + 3 * joints[:, None] + np.arange(3)
    return contacts, vel


def foot_contact_term(pred_y, data_y, contact_cols, vel_cols):
    """The foot-contact term of ``loss.foot_contact``, from un-normalised (B, y_dim) rows:
    mean over the batch of sum_f c_f |v_f|^2, with c_f the data's contact label of contact
    joint f (clipped to [0, 1]) and v_f the predicted velocity of that joint (cm/frame, the
    world displacement to the next frame in the root frame)."""
    return _contact_weighted(data_y, contact_cols, pred_y[:, vel_cols])


def foot_position_columns(layout, contact_joints):
    """Y's columns for :func:`foot_position_term`: the 4 contact labels (4,) and each
    contact joint's horizontal position, x and z (4, 2)."""
    contacts, _ = foot_columns(layout, contact_joints)
    joints = np.asarray(contact_joints, int)
    pos = layout.y_joint_pos + 3 * joints[:, None] + np.array([0, 2])
    return contacts, pos


def foot_position_term(pred_y, data_y, contact_cols, pos_cols):
    """The stance-foot position term of ``loss.foot_position``, from un-normalised (B,
    y_dim) rows: mean over the batch of sum_f c_f |p_f - q_f|^2, with c_f the data's
    contact label of contact joint f (clipped to [0, 1]) and p_f, q_f the predicted and
    the data's horizontal position of that joint in the root frame (cm).

    Why this error: the controller places a joint halfway (``joint_smooth``) between its
    last position moved by the predicted velocity and the predicted position in the new
    root frame. For a foot on the ground the second half moves it by the data's own
    displacement plus this error, turned by the root's yaw change, so the error's length
    is what that half slides beyond the data."""
    return _contact_weighted(data_y, contact_cols, pred_y[:, pos_cols] - data_y[:, pos_cols])


def _contact_weighted(data_y, contact_cols, vectors):
    """mean over the batch of sum_f c_f |vectors_f|^2, c_f the data's contact label of
    contact f clipped to [0, 1]; ``vectors`` (B, F, k) over the F contact joints."""
    c = jnp.clip(data_y[:, contact_cols], 0.0, 1.0)
    return jnp.mean(jnp.sum(c * jnp.sum(vectors * vectors, axis=-1), axis=-1))
