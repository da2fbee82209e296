import jax
import jax.numpy as jnp
import numpy as np
import pytest

from rdrl_jax import networks as nw


def test_mlp_init_truncated_normal_zero_bias():
    mlp = nw.MLP((256, 256), 3)
    params = mlp.init(jax.random.key(0), jnp.zeros((1, 40)))["params"]
    k = np.asarray(params["Dense_0"]["kernel"])
    assert k.shape == (40, 256)
    assert 0.012 < k.std() < 0.02  # truncated at 2 std, so a bit under 0.02
    assert np.abs(k).max() <= 0.04 + 1e-6
    for name in ("Dense_0", "Dense_1", "Dense_2"):
        assert np.all(np.asarray(params[name]["bias"]) == 0)
    assert "LayerNorm_0" in params and "LayerNorm_1" in params and "LayerNorm_2" not in params


def test_critic_ensemble_stacked_and_independent():
    crit = nw.CriticEnsemble((32, 32), num_critics=5)
    obs, act = jnp.ones((7, 4)), jnp.ones((7, 2))
    params = crit.init(jax.random.key(1), obs, act)
    leaves = jax.tree.leaves(params)
    assert all(x.shape[0] == 5 for x in leaves)
    kernel = params["params"]["VmapCritic_0"]["MLP_0"]["Dense_0"]["kernel"]
    assert not np.allclose(kernel[0], kernel[1])  # members initialised independently
    q = crit.apply(params, obs, act)
    assert q.shape == (5, 7)
    # member j of the ensemble is exactly a single Critic with the j-th slice of the parameters
    single = nw.Critic((32, 32))
    p2 = jax.tree.map(lambda x: x[2], params["params"]["VmapCritic_0"])
    np.testing.assert_allclose(single.apply({"params": p2}, obs, act), q[2], rtol=1e-6)


def test_actor_log_std_range_and_bounds():
    actor = nw.TanhGaussianActor(3, (16,))
    params = actor.init(jax.random.key(0), jnp.zeros((1, 5)))
    big = jax.tree.map(lambda x: x * 1e3, params)  # saturate the tanh of log_std
    _, log_std = actor.apply(big, 10 * jax.random.normal(jax.random.key(1), (100, 5)))
    assert float(log_std.min()) >= -5.0 - 1e-5 and float(log_std.max()) <= 2.0 + 1e-5
    assert float(log_std.min()) < -4.9 and float(log_std.max()) > 1.9
    low, high = jnp.array([-1.0, 0.0, -2.0]), jnp.array([1.0, 0.81, 2.0])
    mean, log_std = actor.apply(params, jnp.ones((50, 5)))
    a, logp = nw.sample_tanh_gaussian(mean, log_std, jax.random.key(2), low, high)
    assert bool(jnp.all((a >= low) & (a <= high)))
    assert logp.shape == (50,)


def _layer_norm(x, p, eps=1e-6):
    mu, var = x.mean(-1, keepdims=True), x.var(-1, keepdims=True)
    return (x - mu) / np.sqrt(var + eps) * p["scale"] + p["bias"]


def _mish(x):
    return x * np.tanh(np.log1p(np.exp(x)))


@pytest.mark.parametrize("jit", [False, True])
def test_gaussian_actor_has_the_reference_shape(jit):
    """Reference difference 5: the reference's GaussianActor is 2 x (Linear-LN-Mish), a plain Linear(w, w), then the
    mean and log-std heads (for hidden = 3 x w); written out by hand in numpy here."""
    actor = nw.TanhGaussianActor(3, (16, 16, 16))
    params = actor.init(jax.random.key(0), jnp.zeros((1, 5)))
    params = jax.tree.map(lambda x: x + 0.3 * jax.random.normal(jax.random.key(1), x.shape), params)  # not ~0
    p = jax.tree.map(np.asarray, params["params"])
    assert set(p) == {"MLP_0", "mean", "log_std"}
    assert set(p["MLP_0"]) == {"Dense_0", "LayerNorm_0", "Dense_1", "LayerNorm_1", "Dense_2"}  # no 3rd norm
    assert p["MLP_0"]["Dense_2"]["kernel"].shape == (16, 16)
    assert p["mean"]["kernel"].shape == p["log_std"]["kernel"].shape == (16, 3)
    obs = np.asarray(jax.random.normal(jax.random.key(2), (7, 5)))
    x = obs
    for i in range(2):
        d = p["MLP_0"][f"Dense_{i}"]
        x = _mish(_layer_norm(x @ d["kernel"] + d["bias"], p["MLP_0"][f"LayerNorm_{i}"]))
    x = x @ p["MLP_0"]["Dense_2"]["kernel"] + p["MLP_0"]["Dense_2"]["bias"]  # plain: no norm, no activation
    want_mean = x @ p["mean"]["kernel"] + p["mean"]["bias"]
    want_log_std = -5.0 + 3.5 * (np.tanh(x @ p["log_std"]["kernel"] + p["log_std"]["bias"]) + 1.0)
    fn = jax.vmap(actor.apply, (None, 0))  # vmapped over a leading batch of observation sets
    fn = jax.jit(fn) if jit else fn
    mean, log_std = fn(params, jnp.stack([obs, obs]))
    np.testing.assert_allclose(mean[1], want_mean, rtol=2e-4, atol=2e-5)
    np.testing.assert_allclose(log_std[0], want_log_std, rtol=2e-4, atol=2e-5)


def test_zero_init_output_zeroes_only_the_mean_head():
    """Reference difference 10: residual RL's actor starts with a zero mean (a zero correction); its log-std head keeps
    the usual initialisation (reference ``SACBaseResidualRLAgent`` zeroes ``fc_mean`` only), so log std depends
    on the input from the start instead of being the constant -1.5 of a zeroed head."""
    actor = nw.TanhGaussianActor(2, (16, 16), zero_init_output=True)
    params = actor.init(jax.random.key(0), jnp.zeros((1, 4)))
    obs = 5.0 * jax.random.normal(jax.random.key(1), (64, 4))
    mean, log_std = jax.jit(actor.apply)(params, obs)
    assert bool(jnp.all(mean == 0.0))
    assert not bool(jnp.all(params["params"]["log_std"]["kernel"] == 0.0))
    assert float(jnp.std(log_std)) > 1e-4
    np.testing.assert_allclose(log_std, -1.5, atol=0.5)  # still near the middle of [-5, 2]


def test_tanh_gaussian_log_prob_is_change_of_variables():
    """Compare with a direct density: N(u) / |da/du|, da/du = (1 - tanh(u)^2) (high - low) / 2."""
    mean, log_std = jnp.array([[0.3, -0.2]]), jnp.array([[-0.5, 0.1]])
    low, high = jnp.array([-1.0, 0.0]), jnp.array([1.0, 0.81])
    key = jax.random.key(3)
    a, logp = nw.sample_tanh_gaussian(mean, log_std, key, low, high)
    u = mean + jnp.exp(log_std) * jax.random.normal(key, mean.shape)
    std = np.exp(np.asarray(log_std, np.float64))
    un = np.asarray(u, np.float64)
    gauss = -0.5 * ((un - np.asarray(mean)) / std) ** 2 - np.log(std) - 0.5 * np.log(2 * np.pi)
    jac = np.log((1 - np.tanh(un) ** 2) * (np.asarray(high) - np.asarray(low)) / 2)
    np.testing.assert_allclose(logp, (gauss - jac).sum(-1), rtol=1e-5)
    np.testing.assert_allclose(nw.box_to_unit(a, low, high), np.tanh(un), atol=1e-6)


def test_deterministic_actor_in_bounds_and_zero_init():
    actor = nw.DeterministicActor(2, (8,), zero_init_output=True)
    params = actor.init(jax.random.key(0), jnp.zeros((1, 3)))
    out = actor.apply(params, jax.random.normal(jax.random.key(1), (10, 3)))
    assert bool(jnp.all(out == 0))  # zero last layer: a zero correction (residual RL)


@pytest.mark.parametrize("jit", [False, True])
def test_actor_apply_under_jit_and_vmap(jit):
    actor = nw.TanhGaussianActor(2, (8,))
    keys = jax.random.split(jax.random.key(0), 3)
    params = jax.vmap(lambda k: actor.init(k, jnp.zeros((1, 4))))(keys)  # 3 seeds' parameters
    obs = jnp.ones((3, 6, 4))
    fn = jax.vmap(lambda p, o: actor.apply(p, o)[0])
    fn = jax.jit(fn) if jit else fn
    mean = fn(params, obs)
    assert mean.shape == (3, 6, 2)
    np.testing.assert_allclose(mean[1], actor.apply(jax.tree.map(lambda x: x[1], params), obs[1])[0], rtol=1e-5)


def test_body_variants_same_parameters_and_bf16_stays_close_to_float32():
    obs, act = jax.random.normal(jax.random.key(3), (64, 6)), jax.random.uniform(jax.random.key(4), (64, 2))
    f32 = nw.CriticEnsemble((64, 64), 2)
    bf16 = nw.CriticEnsemble((64, 64), 2, body=nw.Body(dtype="bfloat16"))
    params = f32.init(jax.random.key(0), obs, act)
    # Mixed precision changes no parameter: the same tree (names, shapes, float32) serves both.
    p16 = bf16.init(jax.random.key(0), obs, act)
    assert jax.tree.structure(p16) == jax.tree.structure(params)
    assert all(x.dtype == jnp.float32 for x in jax.tree.leaves(p16))
    params = jax.tree.map(lambda x: x * 20.0, params)  # weights large enough that Q is not ~0
    q32, q16 = f32.apply(params, obs, act), bf16.apply(params, obs, act)
    assert q16.dtype == jnp.float32  # the output layer is float32
    rel = float(jnp.linalg.norm(q16 - q32) / jnp.linalg.norm(q32))
    assert 1e-5 < rel < 3e-2  # bfloat16 hidden layers: visibly rounded, but the same function
    # rdrl_jax.layers' recomputing LayerNorm + Mish op (the fused body): the same parameters and function
    fused = nw.CriticEnsemble((64, 64), 2, body=nw.Body(fused=True))
    assert jax.tree.structure(fused.init(jax.random.key(0), obs, act)) == jax.tree.structure(params)
    np.testing.assert_allclose(fused.apply(params, obs, act), q32, rtol=1e-4, atol=1e-5)
    # no LayerNorm: its parameters are gone, the Dense ones stay
    bare = nw.CriticEnsemble((64, 64), 2, body=nw.Body("relu", layer_norm=False)).init(jax.random.key(0), obs, act)
    names = set(bare["params"]["VmapCritic_0"]["MLP_0"])
    assert names == {"Dense_0", "Dense_1", "Dense_2"}


@pytest.mark.parametrize("kw", [dict(activation="gelu"), dict(compute_dtype="float16")])
def test_body_of_rejects_unknown_settings(kw):
    from rdrl_jax.agents import SAC, SACConfig

    with pytest.raises(ValueError, match="valid:"):
        SAC.build(SACConfig(**kw), 4, 2, -jnp.ones(2), jnp.ones(2))
