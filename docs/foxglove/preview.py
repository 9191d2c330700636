"""Render docs/live_view.png: the live view's layout drawn with matplotlib from the messages a
Foxglove client received (no Foxglove app runs here). Usage, with a demo serving the view::

    multicam-drive demo --perception oracle --view --scenario complex --duration 20 &
    python docs/foxglove/preview.py --port 8765 --out docs/live_view.png --at 0.72 --branch avoid

It subscribes like Foxglove does (test/helpers/foxglove_client.py speaks the protocol),
keeps everything until the demo ends, and draws the three Image panels (with their
annotations), the top-down view, the Plot panels and the decision text of the shipped layout
(docs/foxglove/layout.json) at the moment ``--at`` (a fraction of the run).
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / 'test'))

from helpers.foxglove_client import wait_for_port, watch  # noqa: E402

TOPICS = ['/left/image', '/center/image', '/right/image', '/left/annotations',
          '/center/annotations', '/right/annotations', '/top_down', '/indicators', '/decision',
          '/cmd_vel', '/command']


def _image(msg) -> np.ndarray:
    a = np.frombuffer(msg.data, np.uint8)
    channels = {'rgb8': 3, 'mono8': 1}[msg.encoding]
    a = a.reshape(msg.height, msg.step)[:, :msg.width * channels]
    return a.reshape(msg.height, msg.width, channels).squeeze()


def _nearest(items, t):
    return min(items, key=lambda m: abs(m[0] - t))[1]


def render(got: dict, out: Path, at: float, branch: str = '') -> None:
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    m = got['messages']
    ind = m['/indicators']
    t0, t1 = ind[0][0], ind[-1][0]
    t = t0 + at * (t1 - t0)
    if branch:
        t = next((k for k, d in m['/decision'] if k >= t and d['branch'] == branch), t)
    fig = plt.figure(figsize=(16, 9), facecolor='#1b1b22')
    grid = fig.add_gridspec(3, 6, height_ratios=[1.0, 1.25, 0.35], hspace=0.3, wspace=0.25)
    for i, cam in enumerate(('left', 'center', 'right')):
        ax = fig.add_subplot(grid[0, 2 * i:2 * i + 2])
        img = _image(_nearest(m[f'/{cam}/image'], t))
        ax.imshow(img)
        ann = _nearest(m[f'/{cam}/annotations'], t)
        for p in ann.points:
            xs, ys = [q.x for q in p.points], [q.y for q in p.points]
            if len(p.outline_colors) == len(xs):
                cols = [(c.r, c.g, c.b) for c in p.outline_colors]
                ax.scatter(xs, ys, c=cols, s=4)
            else:
                c = p.outline_color
                ax.plot(xs, ys, color=(c.r, c.g, c.b), lw=1)
        for tx in ann.texts:
            ax.text(tx.position.x, tx.position.y + 10, tx.text, color='white', fontsize=10,
                    bbox={'facecolor': 'black', 'alpha': 0.6, 'pad': 2})
        ax.set_title(f'/{cam}/image + /{cam}/annotations', color='w', fontsize=10)
        ax.axis('off')
    ax = fig.add_subplot(grid[1, 0:2])
    ax.imshow(_image(_nearest(m['/top_down'], t)))
    ax.set_title('/top_down (simulator)', color='w', fontsize=10)
    ax.axis('off')

    def plot(ax, series, title):
        ax.set_facecolor('#24242c')
        for label, xs, ys in series:
            ax.plot(xs, ys, lw=1.2, label=label)
        ax.axvline((t - t0) * 1e-9, color='w', lw=0.6, ls='--')
        ax.set_title(title, color='w', fontsize=10)
        ax.tick_params(colors='#c0c0c0', labelsize=8)
        ax.legend(fontsize=7, loc='lower left', ncol=3, framealpha=0.4)
        ax.set_xlabel('s', color='#c0c0c0', fontsize=8)

    ts = np.array([(k - t0) * 1e-9 for k, _ in ind])
    plot(fig.add_subplot(grid[1, 2:4]),
         [(k, ts, [v[k] for _, v in ind]) for k in ('Lc', 'L_l', 'L_r', 'Mc', 'M_l', 'M_r')],
         'Plot: /indicators Lc / L / M')
    cv = m['/cmd_vel']
    tc = np.array([(k - t0) * 1e-9 for k, _ in cv])
    plot(fig.add_subplot(grid[1, 4:6]),
         [('linear_x m/s', tc, [v['linear_x'] for _, v in cv]),
          ('angular_z rad/s', tc, [v['angular_z'] for _, v in cv])], 'Plot: /cmd_vel')
    ax = fig.add_subplot(grid[2, :])
    ax.axis('off')
    dec = _nearest(m['/decision'], t)
    cmd = _nearest(m['/command'], t)
    color = {'keep': '#2e9e3a', 'avoid': '#d9822b', 'navigate': '#2b6fd9'}[dec['branch']]
    ax.text(0.0, 0.5, f" {dec['branch'].upper()} ", color='w', fontsize=16,
            bbox={'facecolor': color, 'pad': 6}, va='center')
    ax.text(0.12, 0.5, f"/decision.text: {dec['text']}      /command: {cmd['command']} "
            f"({cmd['confidence']:.2f})", color='w', fontsize=12, va='center')
    fig.suptitle('multicam_drive live view (docs/foxglove/layout.json), drawn from received '
                 'Foxglove messages', color='w', fontsize=12)
    fig.savefig(out, dpi=80, facecolor=fig.get_facecolor())


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--port', type=int, default=8765)
    ap.add_argument('--out', default='docs/live_view.png')
    ap.add_argument('--at', type=float, default=0.6, help='moment, as a fraction of the run')
    ap.add_argument('--branch', default='', help='the first moment after --at whose decision '
                    'is this branch (keep | avoid | navigate) instead')
    args = ap.parse_args()
    if not wait_for_port(args.port, 120):
        print(f'nothing serves on port {args.port}', file=sys.stderr)
        return 1
    got = watch(args.port, TOPICS, want=10**9, timeout=600)
    render(got, Path(args.out), args.at, args.branch)
    print(f'wrote {args.out}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
