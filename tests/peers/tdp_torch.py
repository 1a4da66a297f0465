#!/usr/bin/env python3
"""A PyTorch implementation of the TDP / DP network, written from
reference/diffusion_policy.md and DESIGN section 3, for checking only: it loads the
safetensors weights the Rust side (tdp_model, tch) wrote, with strict state-dict
loading, so the parameter names and shapes must be the same architecture.

    tdp_torch.py parity DIR     compare with the Rust outputs in DIR (exit 1 if > 1e-4)
    tdp_torch.py bench DIR      latency per chunk and training samples/s, as JSON

DIR holds dims.json (the network's sizes), weights.safetensors, normalizer.json and,
for parity, inputs.safetensors + rust.safetensors. The safetensors format (8-byte
header length, JSON header, raw little-endian data) is read and written here directly.
"""
import json
import math
import struct
import sys
import time

import numpy as np
import torch
from torch import nn

DTYPES = {
    "F32": (np.float32, torch.float32),
    "F64": (np.float64, torch.float64),
    "I64": (np.int64, torch.int64),
    "U8": (np.uint8, torch.uint8),
}


def read_safetensors(path):
    with open(path, "rb") as f:
        data = f.read()
    (n,) = struct.unpack("<Q", data[:8])
    header = json.loads(data[8 : 8 + n])
    body = data[8 + n :]
    out = {}
    for name, info in header.items():
        if name == "__metadata__":
            continue
        np_dtype, _ = DTYPES[info["dtype"]]
        a, b = info["data_offsets"]
        arr = np.frombuffer(body[a:b], dtype=np_dtype).reshape(info["shape"])
        out[name] = torch.from_numpy(arr.copy())
    return out


def write_safetensors(path, tensors):
    header, chunks, offset = {}, [], 0
    names = {np.float32: "F32", np.float64: "F64", np.int64: "I64", np.uint8: "U8"}
    for name, t in tensors.items():
        arr = t.detach().cpu().contiguous().numpy()
        raw = arr.tobytes()
        header[name] = {
            "dtype": names[arr.dtype.type],
            "shape": list(arr.shape),
            "data_offsets": [offset, offset + len(raw)],
        }
        chunks.append(raw)
        offset += len(raw)
    text = json.dumps(header).encode()
    text += b" " * ((8 - len(text) % 8) % 8)
    with open(path, "wb") as f:
        f.write(struct.pack("<Q", len(text)) + text + b"".join(chunks))


# ---- image encoder -------------------------------------------------------------------


def gn(c):
    return nn.GroupNorm(max(1, c // 16), c)


class BasicBlock(nn.Module):
    def __init__(self, cin, cout, stride):
        super().__init__()
        self.conv1 = nn.Conv2d(cin, cout, 3, stride, 1, bias=False)
        self.bn1 = gn(cout)
        self.conv2 = nn.Conv2d(cout, cout, 3, 1, 1, bias=False)
        self.bn2 = gn(cout)
        self.downsample = None
        if stride != 1 or cin != cout:
            self.downsample = nn.Sequential(nn.Conv2d(cin, cout, 1, stride, bias=False), gn(cout))

    def forward(self, x):
        h = torch.relu(self.bn1(self.conv1(x)))
        h = self.bn2(self.conv2(h))
        skip = x if self.downsample is None else self.downsample(x)
        return torch.relu(h + skip)


class Backbone(nn.Module):
    def __init__(self, w):
        super().__init__()
        self.conv1 = nn.Conv2d(3, w, 7, 2, 3, bias=False)
        self.bn1 = gn(w)
        cin = w
        for i, mult in enumerate([1, 2, 4, 8]):
            c = w * mult
            stride = 1 if i == 0 else 2
            setattr(self, f"layer{i + 1}", nn.Sequential(BasicBlock(cin, c, stride), BasicBlock(c, c, 1)))
            cin = c
        self.out_channels = cin

    def forward(self, x):
        x = torch.relu(self.bn1(self.conv1(x)))
        x = nn.functional.max_pool2d(x, 3, 2, 1)
        for i in range(4):
            x = getattr(self, f"layer{i + 1}")(x)
        return x


class ImageEncoder(nn.Module):
    def __init__(self, width, keypoints, feature_dim):
        super().__init__()
        self.backbone = Backbone(width)
        self.keypoints = nn.Conv2d(self.backbone.out_channels, keypoints, 1)
        self.proj = nn.Linear(2 * keypoints, feature_dim)

    def forward(self, x):
        f = self.keypoints(self.backbone(x))
        n, k, h, w = f.shape
        att = torch.softmax(f.reshape(n, k, h * w), dim=-1)
        pos_x, pos_y = np.meshgrid(np.linspace(-1, 1, w), np.linspace(-1, 1, h))
        pos_x = torch.from_numpy(pos_x.reshape(-1)).float()
        pos_y = torch.from_numpy(pos_y.reshape(-1)).float()
        kp = torch.stack([(att * pos_x).sum(-1), (att * pos_y).sum(-1)], dim=-1)
        return torch.relu(self.proj(kp.reshape(n, 2 * k)))


class TrajEncoder(nn.Module):
    def __init__(self, dims, channels, feature_dim):
        super().__init__()
        self.conv1 = nn.Conv3d(1, channels[0], 3, 1, 1)
        self.conv2 = nn.Conv3d(channels[0], channels[1], 3, 2, 1)
        self.conv3 = nn.Conv3d(channels[1], channels[2], 3, 1, 1)
        cells = math.prod((d + 1) // 2 for d in dims)
        self.proj = nn.Linear(channels[2] * cells, feature_dim)

    def forward(self, g):
        h = torch.relu(self.conv3(torch.relu(self.conv2(torch.relu(self.conv1(g))))))
        return self.proj(h.flatten(1))


# ---- conditional U-Net ---------------------------------------------------------------


class SinusoidalPosEmb(nn.Module):
    def __init__(self, dim):
        super().__init__()
        self.dim = dim

    def forward(self, t):
        half = self.dim // 2
        freqs = torch.exp(torch.arange(half) * -(math.log(10000) / (half - 1)))
        arg = t.float()[:, None] * freqs[None, :]
        return torch.cat([arg.sin(), arg.cos()], dim=-1)


class Conv1dBlock(nn.Module):
    def __init__(self, cin, cout, k, groups):
        super().__init__()
        self.block = nn.Sequential(nn.Conv1d(cin, cout, k, padding=k // 2), nn.GroupNorm(groups, cout), nn.Mish())

    def forward(self, x):
        return self.block(x)


class ResBlock(nn.Module):
    def __init__(self, cin, cout, cond_dim, k, groups):
        super().__init__()
        self.blocks = nn.ModuleList([Conv1dBlock(cin, cout, k, groups), Conv1dBlock(cout, cout, k, groups)])
        self.cond_encoder = nn.Sequential(nn.Mish(), nn.Linear(cond_dim, 2 * cout))
        self.residual_conv = nn.Conv1d(cin, cout, 1) if cin != cout else nn.Identity()
        self.out = cout

    def forward(self, x, cond):
        h = self.blocks[0](x)
        e = self.cond_encoder(cond).unsqueeze(-1)
        h = e[:, : self.out] * h + e[:, self.out :]
        return self.blocks[1](h) + self.residual_conv(x)


class Down(nn.Module):
    def __init__(self, c):
        super().__init__()
        self.conv = nn.Conv1d(c, c, 3, 2, 1)

    def forward(self, x):
        return self.conv(x)


class Up(nn.Module):
    def __init__(self, c):
        super().__init__()
        self.conv = nn.ConvTranspose1d(c, c, 4, 2, 1)

    def forward(self, x):
        return self.conv(x)


class Unet(nn.Module):
    def __init__(self, action_dim, global_dim, down_dims, k, groups, d):
        super().__init__()
        self.diffusion_step_encoder = nn.Sequential(
            SinusoidalPosEmb(d), nn.Linear(d, 4 * d), nn.Mish(), nn.Linear(4 * d, d)
        )
        cond = d + global_dim
        dims = [action_dim] + list(down_dims)
        in_out = list(zip(dims[:-1], dims[1:]))
        self.down_modules = nn.ModuleList()
        for i, (a, b) in enumerate(in_out):
            last = i == len(in_out) - 1
            self.down_modules.append(
                nn.ModuleList([ResBlock(a, b, cond, k, groups), ResBlock(b, b, cond, k, groups), nn.Identity() if last else Down(b)])
            )
        m = dims[-1]
        self.mid_modules = nn.ModuleList([ResBlock(m, m, cond, k, groups), ResBlock(m, m, cond, k, groups)])
        self.up_modules = nn.ModuleList()
        for a, b in reversed(in_out[1:]):
            self.up_modules.append(nn.ModuleList([ResBlock(2 * b, a, cond, k, groups), ResBlock(a, a, cond, k, groups), Up(a)]))
        self.final_conv = nn.Sequential(Conv1dBlock(down_dims[0], down_dims[0], k, groups), nn.Conv1d(down_dims[0], action_dim, 1))

    def forward(self, x, t, global_cond):
        cond = torch.cat([self.diffusion_step_encoder(t), global_cond], dim=-1)
        x = x.transpose(1, 2)
        skips = []
        for r1, r2, down in self.down_modules:
            x = r2(r1(x, cond), cond)
            skips.append(x)
            x = down(x)
        for r in self.mid_modules:
            x = r(x, cond)
        for r1, r2, up in self.up_modules:
            x = torch.cat([x, skips.pop()], dim=1)
            x = up(r2(r1(x, cond), cond))
        return self.final_conv(x).transpose(1, 2)


class Net(nn.Module):
    def __init__(self, d):
        super().__init__()
        self.d = d
        enc = lambda: ImageEncoder(d["resnet_width"], d["keypoints"], d["image_feature_dim"])
        self.obs_encoder = nn.ModuleDict({"front": enc(), "wrist": enc()})
        self.tdp = d["variant"] == "tdp"
        global_dim = d["n_obs_steps"] * (2 * d["image_feature_dim"] + d["action_dim"])
        if self.tdp:
            self.traj_encoder = TrajEncoder(d["grid_dims"], d["traj_channels"], d["traj_feature_dim"])
            global_dim += d["traj_feature_dim"]
        self.noise_pred_net = Unet(d["action_dim"], global_dim, d["down_dims"], d["kernel_size"], d["n_groups"], d["step_embed_dim"])

    def condition(self, front, wrist, state, grid):
        b, to = state.shape[:2]
        feats = []
        for cam, x in (("front", front), ("wrist", wrist)):
            feats.append(self.obs_encoder[cam](x.flatten(0, 1)).reshape(b, to, -1))
        obs = torch.cat([feats[0], feats[1], state], dim=-1).reshape(b, -1)
        if self.tdp:
            obs = torch.cat([obs, self.traj_encoder(grid)], dim=-1)
        return obs


# ---- diffusion -------------------------------------------------------------------------


def alphas_cumprod(n):
    ab = lambda s: math.cos((s + 0.008) / 1.008 * math.pi / 2) ** 2
    betas = torch.tensor([min(1 - ab((i + 1) / n) / ab(i / n), 0.999) for i in range(n)], dtype=torch.float32)
    return torch.cumprod(1.0 - betas, dim=0)


def ddim(net, cond, x, d):
    ac = alphas_cumprod(d["train_steps"])
    ratio = d["train_steps"] // d["inference_steps"]
    for t in reversed(range(0, d["train_steps"], ratio)):
        eps = net.noise_pred_net(x, torch.tensor([t]), cond)
        ab_t = ac[t]
        ab_p = ac[t - ratio] if t - ratio >= 0 else torch.tensor(1.0)
        x0 = ((x - (1 - ab_t).sqrt() * eps) / ab_t.sqrt()).clamp(-1, 1)
        x = ab_p.sqrt() * x0 + (1 - ab_p).sqrt() * eps
    return x


def loss_of(net, d, batch):
    ac = alphas_cumprod(d["train_steps"])
    ab = ac[batch["t"]].reshape(-1, 1, 1)
    noisy = ab.sqrt() * batch["action"] + (1 - ab).sqrt() * batch["eps"]
    cond = net.condition(batch["front"], batch["wrist"], batch["state"], batch["grid"])
    pred = net.noise_pred_net(noisy, batch["t"], cond)
    return nn.functional.mse_loss(pred, batch["eps"])


def load(dir_):
    d = json.load(open(f"{dir_}/dims.json"))
    net = Net(d)
    net.load_state_dict(read_safetensors(f"{dir_}/weights.safetensors"), strict=True)
    norm = json.load(open(f"{dir_}/normalizer.json"))
    return d, net, norm


def policy_image(rgb_u8, crop):
    """rgb8 (H, W, 3) -> centre crop -> (1, 3, h, w) in [-1, 1], as Policy::encode_camera."""
    h, w = rgb_u8.shape[:2]
    ch, cw = crop
    y0, x0 = (h - ch) // 2, (w - cw) // 2
    x = rgb_u8[y0 : y0 + ch, x0 : x0 + cw].permute(2, 0, 1).unsqueeze(0).float()
    return x / 127.5 - 1.0


def chunk(net, d, norm, inputs):
    """Encoders for every observation step + trajectory + DDIM -> actions in robot units."""
    to = d["n_obs_steps"]
    scale = torch.tensor(norm["state"]["scale"])
    offset = torch.tensor(norm["state"]["offset"])
    front = torch.cat([net.obs_encoder["front"](policy_image(inputs["front_u8"][i], d["crop"])) for i in range(to)])
    wrist = torch.cat([net.obs_encoder["wrist"](policy_image(inputs["wrist_u8"][i], d["crop"])) for i in range(to)])
    state = (inputs["states"].float() * scale + offset).unsqueeze(0)
    obs = torch.cat([front.unsqueeze(0), wrist.unsqueeze(0), state], dim=-1).reshape(1, -1)
    if net.tdp:
        obs = torch.cat([obs, net.traj_encoder(inputs["grid"])], dim=-1)
    x0 = ddim(net, obs, inputs["noise"], d)
    a_scale = torch.tensor(norm["action"]["scale"])
    a_offset = torch.tensor(norm["action"]["offset"])
    return (x0 - a_offset) / a_scale


def parity(dir_):
    d, net, norm = load(dir_)
    inputs = read_safetensors(f"{dir_}/inputs.safetensors")
    rust = read_safetensors(f"{dir_}/rust.safetensors")
    batch = {k[len("batch.") :]: v for k, v in inputs.items() if k.startswith("batch.")}
    report = {}
    with torch.no_grad():
        cond = net.condition(batch["front"], batch["wrist"], batch["state"], batch["grid"])
        eps = net.noise_pred_net(batch["noisy"], batch["t"], cond)
        report["noise_prediction"] = (eps - rust["eps_pred"]).abs().max().item()
        actions = chunk(net, d, norm, inputs)
        report["ddim_actions"] = (actions - rust["ddim_actions"].float()).abs().max().item()
    opt = torch.optim.AdamW(net.parameters(), lr=d["lr"], betas=tuple(d["betas"]), weight_decay=d["weight_decay"])
    opt.zero_grad()
    loss0 = loss_of(net, d, batch)
    loss0.backward()
    opt.step()
    with torch.no_grad():
        loss1 = loss_of(net, d, batch)
    report["loss_before_step"] = abs(loss0.item() - rust["loss0"].item())
    report["loss_after_step"] = abs(loss1.item() - rust["loss1"].item())
    report["torch_loss_before_step"] = loss0.item()
    report["torch_loss_after_step"] = loss1.item()
    print(json.dumps(report))
    tol = 1e-4
    bad = [k for k, v in report.items() if not k.startswith("torch_") and not v <= tol]
    if bad:
        print(f"parity FAILED (> {tol}): {bad}", file=sys.stderr)
        sys.exit(1)


def bench(dir_):
    d, net, norm = load(dir_)
    torch.set_num_threads(d["threads"])
    g = torch.Generator().manual_seed(0)
    h, w = d["image_hw"]
    to, a = d["n_obs_steps"], d["action_dim"]
    rgb = lambda: torch.randint(0, 256, (h, w, 3), generator=g, dtype=torch.uint8)
    grid = torch.rand([1, 1] + d["grid_dims"], generator=g)
    state = torch.zeros(to, a, dtype=torch.float64)
    times = []
    net.eval()
    with torch.no_grad():
        for i in range(d["warmup"] + d["iterations"]):
            inputs = {
                "front_u8": torch.stack([rgb(), rgb()]),
                "wrist_u8": torch.stack([rgb(), rgb()]),
                "states": state,
                "grid": grid,
                "noise": torch.randn(1, d["horizon"], a, generator=g),
            }
            t0 = time.perf_counter()
            # Encoders for the newest frame of each camera (the older step's features
            # would be cached, as the Rust policy does), trajectory, DDIM.
            f = net.obs_encoder["front"](policy_image(inputs["front_u8"][1], d["crop"]))
            wr = net.obs_encoder["wrist"](policy_image(inputs["wrist_u8"][1], d["crop"]))
            obs = torch.cat([torch.cat([f, f]), torch.cat([wr, wr]), state.float()], dim=-1).reshape(1, -1)
            if net.tdp:
                obs = torch.cat([obs, net.traj_encoder(grid)], dim=-1)
            ddim(net, obs, inputs["noise"], d)
            if i >= d["warmup"]:
                times.append((time.perf_counter() - t0) * 1000)
    times.sort()
    pct = lambda p: times[min(len(times) - 1, int(round(p / 100 * (len(times) - 1))))]
    net.train()
    torch.set_num_threads(d.get("train_threads", d["threads"]))
    b = d["train_batch"]
    ch, cw = d["crop"]
    batch = {
        "front": torch.rand(b, to, 3, ch, cw) * 2 - 1,
        "wrist": torch.rand(b, to, 3, ch, cw) * 2 - 1,
        "state": torch.rand(b, to, a) * 2 - 1,
        "grid": torch.rand([b, 1] + d["grid_dims"]),
        "action": torch.rand(b, d["horizon"], a) * 2 - 1,
        "eps": torch.randn(b, d["horizon"], a),
        "t": torch.randint(0, d["train_steps"], (b,)),
    }
    opt = torch.optim.AdamW(net.parameters(), lr=1e-4, betas=(0.95, 0.999), weight_decay=1e-6)
    step_times = []
    for i in range(1 + d["train_steps_timed"]):
        t0 = time.perf_counter()
        opt.zero_grad()
        loss_of(net, d, batch).backward()
        opt.step()
        if i > 0:
            step_times.append(time.perf_counter() - t0)
    print(
        json.dumps(
            {
                "p50_ms": pct(50),
                "p99_ms": pct(99),
                "mean_ms": sum(times) / len(times),
                "train_samples_per_s": b * len(step_times) / sum(step_times),
                "threads": d["threads"],
                "train_threads": torch.get_num_threads(),
            }
        )
    )


if __name__ == "__main__":
    if len(sys.argv) != 3 or sys.argv[1] not in ("parity", "bench"):
        print(__doc__, file=sys.stderr)
        sys.exit(2)
    {"parity": parity, "bench": bench}[sys.argv[1]](sys.argv[2])
