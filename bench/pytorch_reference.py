"""PyTorch reference timings of clothwm's world-model nets, for `clothwm bench models --json`.

The same nets, batch sizes and optimiser as `worldmodel::bench_models` (the study's
World Models nets, after Ha & Schmidhuber): the study's
VAE (64 x 64 x 3, conv 32-64-128-256, latent 32, deconv 5-5-6-6; summed squared error + KL; Adam
1e-3, batch 32), encoding in batches of 256, the MDN-RNN (LSTM 256 over latent 32 + action 8, a
5-Gaussian diagonal mixture head plus reward and done; batch 16 x 32 steps, BPTT, Adam) and one
LSTM + head step at batch 1. Not part of the build or the tests; needs `pip install torch`.

    python3 bench/pytorch_reference.py --threads 2

prints one JSON object with the keys of `clothwm bench models --json`.
"""

import argparse
import json
import time

import torch
from torch import nn


class Vae(nn.Module):
    def __init__(self, latent=32):
        super().__init__()
        self.enc = nn.Sequential(
            nn.Conv2d(3, 32, 4, 2), nn.ReLU(),
            nn.Conv2d(32, 64, 4, 2), nn.ReLU(),
            nn.Conv2d(64, 128, 4, 2), nn.ReLU(),
            nn.Conv2d(128, 256, 4, 2), nn.ReLU(),
        )
        self.mu = nn.Linear(1024, latent)
        self.logvar = nn.Linear(1024, latent)
        self.fc = nn.Linear(latent, 1024)
        self.dec = nn.Sequential(
            nn.ConvTranspose2d(1024, 128, 5, 2), nn.ReLU(),
            nn.ConvTranspose2d(128, 64, 5, 2), nn.ReLU(),
            nn.ConvTranspose2d(64, 32, 6, 2), nn.ReLU(),
            nn.ConvTranspose2d(32, 3, 6, 2), nn.Sigmoid(),
        )

    def encode(self, x):
        h = self.enc(x).flatten(1)
        return self.mu(h), self.logvar(h)

    def forward(self, x):
        mu, logvar = self.encode(x)
        z = mu + torch.randn_like(mu) * (0.5 * logvar).exp()
        return self.dec(self.fc(z)[:, :, None, None]), mu, logvar


class Mdrnn(nn.Module):
    def __init__(self, latent=32, action=8, hidden=256, gaussians=5):
        super().__init__()
        self.latent, self.gaussians = latent, gaussians
        self.lstm = nn.LSTM(latent + action, hidden, batch_first=True)
        self.cell = nn.LSTMCell(latent + action, hidden)
        self.head = nn.Linear(hidden, gaussians * (2 * latent + 1) + 2)

    def nll(self, out, target):
        g, l = self.gaussians, self.latent
        mu = out[..., : g * l].unflatten(-1, (g, l))
        log_sigma = out[..., g * l : 2 * g * l].unflatten(-1, (g, l))
        log_pi = out[..., 2 * g * l : 2 * g * l + g].log_softmax(-1)
        t = target.unsqueeze(-2)
        log_n = (-0.5 * ((t - mu) / log_sigma.exp()) ** 2 - log_sigma - 0.9189385).sum(-1)
        return -(log_pi + log_n).logsumexp(-1).mean()


def time_it(n, f):
    f()
    start = time.perf_counter()
    for _ in range(n):
        f()
    return (time.perf_counter() - start) / n


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--threads", type=int, default=2)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)

    vae = Vae()
    opt = torch.optim.Adam(vae.parameters(), lr=1e-3)
    x = torch.rand(32, 3, 64, 64)

    def vae_step():
        recon, mu, logvar = vae(x)
        loss = ((recon - x) ** 2).sum() / 32
        loss = loss - 0.5 * (1 + logvar - mu**2 - logvar.exp()).sum() / 32
        opt.zero_grad()
        loss.backward()
        opt.step()

    vae_s = time_it(8, vae_step)
    frames = torch.rand(256, 3, 64, 64)
    with torch.no_grad():
        encode_s = time_it(2, lambda: vae.encode(frames))

    m = Mdrnn()
    m_opt = torch.optim.Adam(m.parameters(), lr=1e-3)
    seq = torch.randn(16, 33, 40)

    def mdrnn_step():
        out, _ = m.lstm(seq[:, :-1])
        head = m.head(out)
        loss = m.nll(head[..., :-2], seq[:, 1:, :32])
        loss = loss + ((head[..., -2] - 0.1) ** 2).mean()
        loss = loss + nn.functional.binary_cross_entropy_with_logits(head[..., -1], torch.zeros(16, 32))
        m_opt.zero_grad()
        loss.backward()
        m_opt.step()

    mdrnn_s = time_it(8, mdrnn_step)
    step_in = torch.randn(1, 40)
    state = (torch.zeros(1, 256), torch.zeros(1, 256))
    with torch.no_grad():
        lstm_s = time_it(2000, lambda: m.head(m.cell(step_in, state)[0]))

    print(json.dumps({
        "threads": args.threads,
        "torch": torch.__version__,
        "vae_train_img_per_s": 32 / vae_s,
        "vae_encode_img_per_s": 256 / encode_s,
        "mdrnn_train_seq_per_s": 16 / mdrnn_s,
        "lstm_step_us": lstm_s * 1e6,
    }))


if __name__ == "__main__":
    main()
