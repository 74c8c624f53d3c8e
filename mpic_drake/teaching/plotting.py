"""Plot of one demonstration: TCP position and F/T force over time, the MP pieces shaded."""

from __future__ import annotations

from pathlib import Path

from mpic_drake.teaching.recording import Demonstration

_SEGMENT_COLOURS = ("#dde8f5", "#f5e6d6", "#e0f0dc", "#efe0f2", "#f2f0d8")


def plot_demonstration(demo: Demonstration, path, title: str | None = None) -> Path:
    """Writes a PNG with the TCP position (top) and the F/T force (bottom) of ``demo``.

    The demonstration segments in ``demo.metadata["segments"]`` (if any) are shaded and named;
    when the recording carries the simulation's contact truth (channel ``contact_force``), its
    ``f_z`` is drawn dashed under the measured one, and the hand's force (channel
    ``hand_wrench``) dotted, to show that the F/T sensor does not see the hand.

    Args:
        demo: the demonstration.
        path: the PNG to write.
        title: figure title (default: the scenario and seed from the metadata).

    Returns:
        The path written.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = demo.t - demo.t[0]
    fig, (ax_p, ax_f) = plt.subplots(2, 1, figsize=(9.0, 6.2), sharex=True)
    segments = demo.metadata.get("segments") or []
    for ax in (ax_p, ax_f):
        for i, seg in enumerate(segments):
            ax.axvspan(seg["t_start"], seg["t_end"], color=_SEGMENT_COLOURS[i % 5], zorder=0)
    for seg in segments:
        ax_p.text(0.5 * (seg["t_start"] + seg["t_end"]), 1.02, seg["name"],
                  transform=ax_p.get_xaxis_transform(), ha="center", va="bottom", fontsize=8)
    p0 = demo.position[0]
    for k, (label, colour) in enumerate(zip("xyz", ("C0", "C1", "C2"), strict=True)):
        ax_p.plot(t, (demo.position[:, k] - p0[k]) * 1e3, colour,
                  label=f"$t_{label} - t_{label}(0)$")
    ax_p.set_ylabel("TCP position [mm]")
    ax_p.legend(loc="lower left", fontsize=8, ncol=3)
    ax_p.grid(alpha=0.3)
    for k, (label, colour) in enumerate(zip("xyz", ("C0", "C1", "C2"), strict=True)):
        ax_f.plot(t, demo.wrench[:, k], colour, lw=1.0, label=f"$F_{label}$ (F/T)")
    if "contact_force" in demo.channels:
        ax_f.plot(t, demo.channels["contact_force"][:, 2], "k--", lw=0.8,
                  label="$F_z$ contact truth")
    if "hand_wrench" in demo.channels:
        ax_f.plot(t, demo.channels["hand_wrench"][:, 2], ":", color="C3", lw=1.0,
                  label="$F_z$ of the hand (not measured)")
    ax_f.set_ylabel("force [N]\n(robot on environment)")
    ax_f.set_xlabel("time [s]")
    ax_f.legend(loc="lower left", fontsize=8, ncol=2)
    ax_f.grid(alpha=0.3)
    meta = demo.metadata
    fig.suptitle(title or f"demonstration: {meta.get('scenario')} (seed {meta.get('seed')}, "
                 f"{meta.get('sample_rate_hz', 0):.0f} Hz)", fontsize=11)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path

