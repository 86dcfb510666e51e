"""The names of the files each command writes into its output folder, and the formats of its
figures: what :class:`omniservo.rundir.RunFolder` owns in a target folder, and replaces."""

from __future__ import annotations

FIGURE_FORMATS = ("png", "pdf", "svg")
"""The file formats of a run's figures (``omniservo run --format``)."""

RUN_FIGURES = ("image", "error", "ray_error", "twist", "pose_error", "joints", "path3d")
"""The figures of a run (file names without their format's suffix; ``joints``: a robot run)."""

RECORDING = "recording.rrd"
"""The name of a run's Rerun recording when ``--rerun`` puts it in the run's own folder."""

COMMANDS = "commands.mcap"
"""The name of the commands (ROS 2 messages, MCAP) when ``--commands-out`` puts them in the
command's own folder."""

RUN_OUTPUTS = (
    "trajectory.csv",
    *(f"{name}.{fmt}" for fmt in FIGURE_FORMATS for name in RUN_FIGURES),
    "video.mp4",
    "video.gif",
    "frames.avi",
    "reference.png",
    "reference_detections.png",
    "reference_detections.csv",
    "joints.csv",
    RECORDING,
    COMMANDS,
    "result.json",
)
"""The files ``omniservo run`` writes into its folder (its marker ``result.json`` last)."""

TRACK_OUTPUTS = ("track.mp4", "track.gif", COMMANDS, "twists.csv")
"""The files ``omniservo track`` writes into its folder (its marker ``twists.csv`` last)."""

COMPARE_OUTPUTS = (*(f"compare.{fmt}" for fmt in FIGURE_FORMATS), "compare.csv")
"""The files ``omniservo compare`` writes into its folder (its marker ``compare.csv`` last)."""

ATLAS_FIGURES = (
    "share-map",
    "share-vs-rotation",
    "share-vs-distance",
    "share-vs-rotation-axis",
    "share-vs-translation-direction",
    "failures",
    "failures-vs-rotation",
    "iterations",
    "path-quality",
)
"""The figures of ``omniservo atlas`` (file names without their format's suffix)."""

ATLAS_OUTPUTS = (
    *(f"{name}.{fmt}" for fmt in FIGURE_FORMATS for name in ATLAS_FIGURES),
    "atlas.html",
    "summary.csv",
)
"""The files ``omniservo atlas`` writes into its folder (its marker ``summary.csv`` last)."""

COMMAND_OUTPUTS = {
    "result.json": RUN_OUTPUTS,
    "twists.csv": TRACK_OUTPUTS,
    "compare.csv": COMPARE_OUTPUTS,
    "summary.csv": ATLAS_OUTPUTS,
}
"""The output names of each command that writes an output folder, by its marker."""
