"""Capture two behaviours of the MAMBA reference implementation as JSON fixtures.

Runs the paper's PyTorch code (github zoharri/mamba, commit 411bdfe) from a checkout given on the command
line and writes small JSON files that the test suite reads; neither the package nor the tests import the
reference or torch.

    python calibration/reference_fixtures.py --reference-dir /path/to/mamba --out tests/data

Needs torch and numpy (any CPU build), nothing else: ``wandb``, which ``tools.py`` imports at module level,
is replaced by an empty stub module before the import. Of the reference only ``tools.py`` and ``networks.py`` are
loaded, each from its path in the checkout under its own name (``networks`` imports ``tools``, found loaded).

Outputs:

* ``reference_window_pairing.json`` -- which time index of a sequence the latent, the embedding and the
  target of every entry of the reference's local-reconstruction ("multi_*") heads come from
  (``models.py: WorldModel._compute_prediction_losses`` with ``tools.py: window_data_repeat``).
* ``reference_init_variance.json`` -- per-input variance shares at initialisation of the RSSM layers that
  read concatenated inputs, and weight statistics (with the inferred initialiser) of the RSSM, the MLP heads,
  the actor and the conv encoder/decoder (``networks.py``, ``tools.py: weight_init`` /
  ``uniform_weight_init``).
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import math
import pathlib
import sys
import types

import numpy as np

REFERENCE_COMMIT = "411bdfe"
TRUNC_STD_FACTOR = 0.87962566103423978  # std of a unit normal truncated to [-2, 2]


def import_reference(reference_dir: pathlib.Path):
    """The reference's `tools` and `networks` modules, loaded from their files in the checkout."""
    if "wandb" not in sys.modules:
        sys.modules["wandb"] = types.ModuleType("wandb")
    modules = []
    for name in ("tools", "networks"):  # in this order: networks.py imports tools
        spec = importlib.util.spec_from_file_location(name, reference_dir / f"{name}.py")
        module = importlib.util.module_from_spec(spec)
        sys.modules[name] = module
        spec.loader.exec_module(module)
        modules.append(module)
    return tuple(modules)


# ---------------------------------------------------------------------------------------------------------
# 1. window pairing
# ---------------------------------------------------------------------------------------------------------


def expected_pairing(seq_idx: np.ndarray, T: int, w: int):
    """Our statement of the rule, checked against the reference's output for every entry."""
    B, L = seq_idx.shape
    p = (w - 1) // 2
    n = np.arange(L * w)
    l, k = n // w, n % w
    feat = seq_idx[:, n % L]
    emb_t = seq_idx[:, l] + k - p
    emb_mask = (emb_t >= 0) & (emb_t <= T - 1)
    emb_time = np.where(emb_mask, emb_t, 0)
    tgt_t = emb_t + 1
    tgt_in = (tgt_t >= 0) & (tgt_t <= T - 1)
    tgt_mask = (tgt_t >= 1) & (tgt_t <= T - 1)
    tgt_time = np.where(tgt_in, tgt_t, 0)
    return feat, emb_time, emb_mask.astype(int), tgt_time, tgt_mask.astype(int)


def pairing_case(tools, B: int, T: int, L: int, w: int, seq_idx: np.ndarray) -> dict:
    import torch

    seq_idx = np.asarray(seq_idx, dtype=np.int64).reshape(B, L)
    # value = time index + 1000 * batch row; a second channel to make sure nothing mixes channels
    code = np.arange(T)[None, :] + 1000 * np.arange(B)[:, None]
    data = torch.tensor(np.stack([code, -code], -1), dtype=torch.float64)  # (B, T, 2)
    rows = np.arange(B)[:, None]

    def decode(values: torch.Tensor) -> np.ndarray:
        v = values.detach().numpy()
        assert np.array_equal(v[..., 0], -v[..., 1])
        out = np.rint(v[..., 0]).astype(np.int64) - 1000 * np.arange(B)[:, None]
        assert out.min() >= 0 and out.max() < T
        return out

    # latents: subsample at the L indices, then tile as the multi heads do
    feat = data[rows, seq_idx]  # (B, L, 2)
    feat_rep = feat.repeat(1, w, 1)  # (B, L*w, 2)
    embed, embed_mask = tools.window_data_repeat(data, w, seq_idx)
    target, target_mask = tools.window_data_repeat(data, w, seq_idx, shift_left=True)

    case = dict(
        B=B,
        T=T,
        L=L,
        w=w,
        sequence_indices=seq_idx.tolist(),
        feat_time=decode(feat_rep).tolist(),
        embed_time=decode(embed).tolist(),
        embed_mask=np.rint(embed_mask[..., 0].numpy()).astype(int).tolist(),
        target_time=decode(target).tolist(),
        target_mask=np.rint(target_mask[..., 0].numpy()).astype(int).tolist(),
    )
    got = [np.array(case[k]) for k in ("feat_time", "embed_time", "embed_mask", "target_time", "target_mask")]
    want = expected_pairing(seq_idx, T, w)
    for name, g, e in zip(("feat_time", "embed_time", "embed_mask", "target_time", "target_mask"), got, want):
        if not np.array_equal(g, e):
            raise AssertionError(f"rule does not hold for {name} in case B={B} T={T} L={L} w={w}")
    return case


def window_pairing(tools) -> dict:
    cases = {}
    cases["a"] = pairing_case(tools, 2, 10, 4, 3, np.array([[0, 9, 4, 4], [9, 0, 1, 8]]))
    np.random.seed(0)
    idx_b = np.array([np.random.choice(np.arange(300), 64, replace=True) for _ in range(2)])
    cases["b"] = pairing_case(tools, 2, 300, 64, 3, idx_b)
    cases["c"] = pairing_case(tools, 1, 12, 5, 5, np.array([[1, 11, 0, 6, 10]]))

    b = cases["b"]
    feat_t = np.array(b["feat_time"])
    tgt_t = np.array(b["target_time"])
    tgt_m = np.array(b["target_mask"]).astype(bool)
    s = np.array(b["sequence_indices"])
    centre = s[:, np.arange(b["L"] * b["w"]) // b["w"]]
    pos_same = (np.arange(b["L"] * b["w"]) % b["L"]) == (np.arange(b["L"] * b["w"]) // b["w"])
    stats = dict(
        frac_feat_is_step_before_target=float(np.mean(feat_t == tgt_t - 1)),
        frac_feat_is_step_before_target_among_unmasked=float(np.mean((feat_t == tgt_t - 1)[tgt_m])),
        frac_feat_is_window_centre=float(np.mean(feat_t == centre)),
        frac_feat_position_is_window_position=float(np.mean(pos_same)),
    )
    return dict(
        source=(
            "MAMBA reference (github zoharri/mamba, commit "
            f"{REFERENCE_COMMIT}): tools.py: window_data_repeat and "
            "models.py: WorldModel._compute_prediction_losses (feat.repeat(1, w, 1) of the latents at the L "
            "sampled indices; embeddings from window_data_repeat(embed, w, idx); targets from "
            "window_data_repeat(data[key], w, idx, shift_left=True)); produced by "
            "calibration/reference_fixtures.py"
        ),
        encoding=(
            "data[b, t] = t + 1000*b run through the reference functions under torch; every stored *_time "
            "is the index into the original sequence of the value the entry holds (padding copies step 0, "
            "so it reads 0 and is told apart by its mask 0)"
        ),
        rule=(
            "entry n = l*w + k (0 <= l < L, 0 <= k < w), p = (w-1)//2, s = sequence_indices[b]: "
            "latent time = s[n mod L] (tiled, not interleaved); embedding time = s[l] + k - p, mask 1 iff "
            "0 <= s[l]+k-p <= T-1 else padding (value of step 0, mask 0); target time = s[l] + k - p + 1, "
            "mask 1 iff 1 <= s[l]+k-p+1 <= T-1 (time 0 is masked by the shift; outside [0, T-1] it is "
            "padding, value of step 0, mask 0)"
        ),
        cases=cases,
        case_b_indices="np.random.seed(0); [np.random.choice(np.arange(300), 64, replace=True) for _ in range(2)]",
        case_b_stats=stats,
    )


# ---------------------------------------------------------------------------------------------------------
# 2. init variance shares and weight statistics
# ---------------------------------------------------------------------------------------------------------

N_SAMPLES = 4096
INPUT_SEED = 123

PROTOCOL = (
    "rng = numpy.random.default_rng(123); N = 4096; draws in this order: "
    "classes = rng.integers(0, 16, size=(N, 16)); z = one_hot(classes, 16).reshape(N, 256) "
    "(variable-major, class-minor, float64); "
    "a = rng.uniform(-1.0, 1.0, size=(N, 2)); "
    "x = silu(rng.standard_normal((N, 64))) with silu(u) = u / (1 + exp(-u)); "
    "h = rng.uniform(-1.0, 1.0, size=(N, 512)); "
    "e = silu(rng.standard_normal((N, 512))). "
    "The same inputs are used for every torch seed. For torch seed s in 0..4: torch.manual_seed(s), then "
    "networks.RSSM is built as models.py: WorldModel.__init__ does with the PRN config. Each layer's weight "
    "W (out, in) is converted to float64 and split by columns in the order the reference concatenates its "
    "inputs: _inp_layers[0] = [stoch z (256) | action a (2)], _cell._layer = [GRU input x (64) | deter h "
    "(512)] (GRUCell.forward concatenates inputs before state), _obs_out_layers[0] = [deter h (512) | "
    "embed e (512)]. V_part = mean over samples and output units of (x_part @ W_part.T)**2; "
    "share_part = V_part / sum(V). No bias in these layers."
)


def silu(u):
    return u / (1.0 + np.exp(-u))


def make_inputs():
    rng = np.random.default_rng(INPUT_SEED)
    N = N_SAMPLES
    classes = rng.integers(0, 16, size=(N, 16))
    z = np.eye(16)[classes].reshape(N, 256)
    a = rng.uniform(-1.0, 1.0, size=(N, 2))
    x = silu(rng.standard_normal((N, 64)))
    h = rng.uniform(-1.0, 1.0, size=(N, 512))
    e = silu(rng.standard_normal((N, 512)))
    return dict(stoch=z, action=a, input=x, deter=h, embed=e)


def build_rssm(networks):
    return networks.RSSM(
        16,  # stoch
        512,  # deter
        64,  # hidden
        1,  # layers_input
        1,  # layers_output
        1,  # rec_depth
        False,  # shared
        16,  # discrete
        "SiLU",
        "LayerNorm",
        "none",  # mean_act
        "sigmoid2",  # std_act
        True,  # temp_post
        0.1,  # min_std
        "gru_layer_norm",
        0.01,  # unimix
        "learned",  # initial
        2,  # num_actions
        512,  # embed
        "cpu",
        -1,  # detach_every
    )


def shares(layer, parts, inputs):
    W = layer.weight.detach().double().numpy()
    sizes = [inputs[p].shape[1] for p in parts]
    assert sum(sizes) == W.shape[1], (sizes, W.shape)
    V, start = {}, 0
    for p, size in zip(parts, sizes):
        y = inputs[p] @ W[:, start : start + size].T
        V[p] = float(np.mean(y**2))
        start += size
    tot = sum(V.values())
    return {p: V[p] / tot for p in parts}, V


def init_candidates(kind: str, fan_in_fwd: int, fan_out_fwd: int, space: int, torch_fan_in: int, outscale=None):
    """Candidate initialisers: name -> (expected weight std, bound on |w| or None, formula text)."""
    c = {}
    fan_avg = (fan_in_fwd + fan_out_fwd) / 2.0
    if kind == "linear":
        sigma = math.sqrt(1.0 / fan_avg) / TRUNC_STD_FACTOR
        c["weight_init"] = (
            sigma * TRUNC_STD_FACTOR,
            2.0 * sigma,
            "tools.py: weight_init: truncated normal, sigma = sqrt(1/fan_avg)/0.8796 cut at +-2 sigma, so "
            "std = sqrt(2/(fan_in+fan_out)); bias zero",
        )
        for s in sorted({1.0} | ({outscale} if outscale is not None else set())):
            lim = math.sqrt(3.0 * s / fan_avg)
            c[f"uniform_weight_init({s:g})"] = (
                lim / math.sqrt(3.0),
                lim,
                f"tools.py: uniform_weight_init({s:g}): U(-lim, lim), lim = sqrt(3*{s:g}/fan_avg), "
                f"std = sqrt({s:g}*2/(fan_in+fan_out)); bias zero",
            )
    else:
        sigma = math.sqrt(1.0 / (fan_avg * space)) / TRUNC_STD_FACTOR
        c["weight_init"] = (
            sigma,
            2.0,
            "tools.py: weight_init conv branch: trunc normal with sigma = sqrt(1/(k*k*(c_in+c_out)/2))/0.8796 "
            "cut at +-2 absolute (no effective truncation), so std = sigma = sqrt(2/(k*k*(c_in+c_out)))/0.8796; "
            "bias zero",
        )
        c["weight_init_if_cut_at_2sigma"] = (
            sigma * TRUNC_STD_FACTOR,
            2.0 * sigma,
            "hypothetical: as the linear branch (cut at +-2 sigma); std = sqrt(2/(k*k*(c_in+c_out)))",
        )
    b = 1.0 / math.sqrt(torch_fan_in)
    c["torch_default"] = (
        b / math.sqrt(3.0),
        b,
        "torch default: kaiming_uniform(a=sqrt(5)) = U(-1/sqrt(fan_in), 1/sqrt(fan_in)) with torch's fan_in "
        "(weight.size(1)*k*k, i.e. out_channels*k*k for ConvTranspose2d); bias U(-1/sqrt(fan_in), 1/sqrt(fan_in))",
    )
    return c


def layer_stats(name: str, m, outscale=None) -> dict:
    import torch
    from torch import nn

    W = m.weight.detach().double().numpy()
    if isinstance(m, nn.Linear):
        kind, fi, fo, space = "linear", int(m.in_features), int(m.out_features), 1
        torch_fan_in = fi
        entry = dict(name=name, type="Linear", in_features=fi, out_features=fo)
    else:
        k = m.kernel_size
        space = k[0] * k[1]
        kind, fi, fo = "conv", int(m.in_channels), int(m.out_channels)
        torch_fan_in = W.shape[1] * space
        entry = dict(
            name=name,
            type=type(m).__name__,
            in_channels=fi,
            out_channels=fo,
            kernel_size=[int(v) for v in k],
        )
    std = float(W.std())
    max_abs = float(np.abs(W).max())
    entry.update(
        weight_std=std,
        weight_min=float(W.min()),
        weight_max=float(W.max()),
        weight_count=int(W.size),
        weight_kurtosis=float(np.mean((W - W.mean()) ** 4) / W.var() ** 2) if W.var() > 0 else None,
        has_bias=m.bias is not None,
    )
    if m.bias is not None:
        bias = m.bias.detach().double().numpy()
        entry["bias_max_abs"] = float(np.abs(bias).max())
        entry["bias_std"] = float(bias.std())
    if max_abs == 0.0:
        entry.update(
            inferred_init=f"uniform_weight_init({outscale:g})" if outscale is not None else "zeros",
            formula="tools.py: uniform_weight_init(0.0): lim = 0, all weights zero; bias zero",
            expected_std=0.0,
            expected_bound=0.0,
            matching_candidates=["zeros"],
        )
        if m.bias is not None:
            entry["bias_init"] = "zeros" if entry["bias_max_abs"] == 0.0 else "nonzero"
        return entry
    cands = init_candidates(kind, fi, fo, space, torch_fan_in, outscale)
    tol = max(0.04, 3.0 / math.sqrt(W.size))
    matches, report = [], {}
    for cname, (e_std, bound, formula) in cands.items():
        ok_std = abs(std / e_std - 1.0) < tol
        ok_bound = max_abs <= bound * (1 + 1e-6)
        # a bound that is reached: only checked where the layer has enough weights to touch it
        ok_reach = W.size < 2000 or bound >= 1.5 or max_abs > 0.95 * bound
        report[cname] = dict(expected_std=e_std, std_ratio=std / e_std, bound=bound, max_abs_over_bound=max_abs / bound)
        if ok_std and ok_bound and ok_reach:
            matches.append(cname)
    if not matches:
        raise AssertionError(f"{name}: no candidate init fits: {report}")
    # where the std cannot tell them apart (uniform and truncated normal of equal std), the tightest bound
    # that the weights do not exceed wins
    best = max(matches, key=lambda c: report[c]["max_abs_over_bound"])
    entry.update(
        inferred_init=best,
        formula=cands[best][2],
        expected_std=cands[best][0],
        std_ratio=report[best]["std_ratio"],
        expected_bound=cands[best][1],
        max_abs_over_bound=report[best]["max_abs_over_bound"],
        matching_candidates=matches,
        candidates=report,
    )
    if m.bias is not None:
        b_zero = entry["bias_max_abs"] == 0.0
        entry["bias_init"] = "zeros" if b_zero else "U(-1/sqrt(fan_in), 1/sqrt(fan_in)) (torch default)"
        if not b_zero:
            assert entry["bias_max_abs"] <= 1.0 / math.sqrt(torch_fan_in)
            entry["bias_bound"] = 1.0 / math.sqrt(torch_fan_in)
    return entry


def module_stats(prefix: str, module, outscale_of=None) -> list:
    from torch import nn

    out = []
    for name, m in module.named_modules():
        if isinstance(m, (nn.Linear, nn.Conv2d, nn.ConvTranspose2d)):
            osc = outscale_of(name) if outscale_of else None
            out.append(layer_stats(f"{prefix}.{name}", m, osc))
    return out


def init_variance(networks) -> dict:
    import torch

    inputs = make_inputs()
    spec = {
        "_inp_layers[0]": (lambda r: r._inp_layers[0], ["stoch", "action"]),
        "_cell._layer": (lambda r: r._cell._layer, ["input", "deter"]),
        "_obs_out_layers[0]": (lambda r: r._obs_out_layers[0], ["deter", "embed"]),
    }
    per_seed = {k: [] for k in spec}
    variances = {k: [] for k in spec}
    rssm_layers = None
    for seed in range(5):
        torch.manual_seed(seed)
        rssm = build_rssm(networks)
        for key, (get, parts) in spec.items():
            sh, V = shares(get(rssm), parts, inputs)
            per_seed[key].append(sh)
            variances[key].append(V)
        if seed == 0:
            rssm_layers = module_stats("rssm", rssm)
            rssm_extra = dict(
                W_initial=dict(shape=list(rssm.W.shape), max_abs=float(rssm.W.detach().abs().max())),
                layernorms="all LayerNorm weights 1, biases 0 (GRU norm over 3*deter included)",
            )
            ln = [m for m in rssm.modules() if isinstance(m, torch.nn.LayerNorm)]
            assert all(bool((m.weight == 1).all()) and bool((m.bias == 0).all()) for m in ln)
    share_layers = {}
    for key, (_, parts) in spec.items():
        share_layers[key] = dict(
            parts=parts,
            per_seed=per_seed[key],
            mean={p: float(np.mean([s[p] for s in per_seed[key]])) for p in parts},
            variance_per_seed=variances[key],
        )

    torch.manual_seed(0)
    heads = {}
    reward = networks.MLP(768, (255,), 2, 128, "SiLU", "LayerNorm", dist="symlog_disc", outscale=0.0, device="cpu")
    heads["reward"] = module_stats("reward", reward, lambda n: 0.0 if n.startswith("mean_layer") else None)
    cont = networks.MLP(768, [], 2, 128, "SiLU", "LayerNorm", dist="binary", device="cpu")
    heads["cont"] = module_stats("cont", cont, lambda n: 1.0 if n.startswith("mean_layer") else None)
    enc = networks.MLP(4, None, 4, 512, "SiLU", "LayerNorm", symlog_inputs=True, device="cpu")
    heads["encoder_mlp"] = module_stats("encoder_mlp", enc)
    dec = networks.MLP(768, {"obs": (4,)}, 4, 512, "SiLU", "LayerNorm", dist="symlog_mse", device="cpu")
    heads["decoder_mlp"] = module_stats("decoder_mlp", dec, lambda n: 1.0 if n.startswith("mean_layer") else None)
    actor = networks.ActionHead(
        768, 2, 2, 128, "SiLU", "LayerNorm", "normal", 1.0, 0.1, 1.0, 0.1, outscale=1.0, unimix_ratio=0.01
    )
    heads["actor"] = module_stats("actor", actor, lambda n: 1.0 if n.startswith("_dist_layer") else None)
    conv_enc = networks.ConvEncoder((64, 64, 3), 32, "SiLU", "LayerNorm", 4, 4)
    heads["conv_encoder"] = module_stats("conv_encoder", conv_enc)
    conv_dec = networks.ConvDecoder(768, (3, 64, 64), 32, "SiLU", "LayerNorm", 4, 4)
    heads["conv_decoder"] = module_stats("conv_decoder", conv_dec)

    return dict(
        source=(
            f"MAMBA reference (github zoharri/mamba, commit {REFERENCE_COMMIT}): networks.py: RSSM (built as "
            "models.py: WorldModel.__init__ with configs.yaml defaults + halfcircle), GRUCell, MLP, ActionHead, "
            "ConvEncoder, ConvDecoder; tools.py: weight_init, uniform_weight_init; produced by "
            "calibration/reference_fixtures.py"
        ),
        protocol=PROTOCOL,
        rssm_config=dict(
            stoch=16, discrete=16, deter=512, hidden=64, layers_input=1, layers_output=1, rec_depth=1,
            shared=False, act="SiLU", norm="LayerNorm", mean_act="none", std_act="sigmoid2", temp_post=True,
            min_std=0.1, cell="gru_layer_norm", unimix=0.01, initial="learned", num_actions=2, embed=512,
            device="cpu", detach_every=-1,
        ),
        seeds=list(range(5)),
        n_samples=N_SAMPLES,
        input_seed=INPUT_SEED,
        input_second_moments={k: float(np.mean(v**2)) for k, v in inputs.items()},
        shares=share_layers,
        weight_stats_seed=0,
        weight_stats_note=(
            "RSSM stats are from torch seed 0; the other modules are built in the order reward, cont, "
            "encoder_mlp, decoder_mlp, actor, conv_encoder, conv_decoder after torch.manual_seed(0). "
            "fan_in/fan_out are the forward in/out sizes (times k*k for convs); torch_default uses torch's own "
            "fan_in = weight.size(1)*k*k"
        ),
        rssm_layers=rssm_layers,
        rssm_extra=rssm_extra,
        modules=heads,
    )


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--reference-dir", required=True, type=pathlib.Path)
    ap.add_argument("--out", default="tests/data", type=pathlib.Path)
    args = ap.parse_args()
    tools, networks = import_reference(args.reference_dir.resolve())
    import torch

    torch.set_num_threads(1)
    args.out.mkdir(parents=True, exist_ok=True)

    pairing = window_pairing(tools)
    a = pairing["cases"]["a"]
    print("case (a): B=2 T=10 L=4 w=3")
    for b in range(2):
        print(f" row {b} indices {a['sequence_indices'][b]}")
        for key in ("feat_time", "embed_time", "embed_mask", "target_time", "target_mask"):
            print(f"  {key:12s} {a[key][b]}")
    print("case (b) stats:", pairing["case_b_stats"])
    print("rule holds for every entry of cases a, b, c")
    (args.out / "reference_window_pairing.json").write_text(json.dumps(pairing, indent=1, allow_nan=False) + "\n")

    init = init_variance(networks)
    for key, v in init["shares"].items():
        print(f"{key}: mean shares {v['mean']}")
    for group in [("rssm", init["rssm_layers"])] + list(init["modules"].items()):
        for e in group[1]:
            print(
                f"  {e['name']:34s} {e['type']:16s} std {e['weight_std']:.5f} -> {e['inferred_init']}"
                f" (ratio {e.get('std_ratio', 0):.3f}) bias {e['has_bias']} {e.get('bias_init', '')}"
            )
    (args.out / "reference_init_variance.json").write_text(json.dumps(init, indent=1, allow_nan=False) + "\n")
    print("wrote", args.out / "reference_window_pairing.json", args.out / "reference_init_variance.json")


if __name__ == "__main__":
    main()
