"""The Foxglove layout to import for a relayswarm run (docs/foxglove-layout.json).

Built with foxglove-sdk's layout types: the 3D panel (top-down on the map frame: ``/map``,
``/links``, ``/robots``), plots of ``/metrics`` against simulated time, and robot 1's
telemetry. ``python -m relayswarm.viewing.layout > docs/foxglove-layout.json`` writes it.
"""

from __future__ import annotations

import json

import foxglove.layouts as fl

from relayswarm.viewing.channels import FRAME


def layout() -> fl.Layout:
    scene = fl.ThreeDeePanel(
        title="deployment",
        config=fl.ThreeDeeConfig(
            fixed_frame=FRAME,
            follow_mode="follow-none",
            camera_state=fl.ThreeDeeCameraState(
                perspective=False, distance=110.0, target_offset=(50.0, 15.0, 0.0), phi=0.0
            ),
            layers={"grid": fl.BaseRendererGridLayerSettings(visible=False)},
        ),
    )

    def plot(title: str, *fields: str) -> fl.PlotPanel:
        return fl.PlotPanel(
            title=title,
            config=fl.PlotConfig(
                paths=[
                    fl.PlotSeries(value=f"/metrics.{f}", timestamp_method="receiveTime")
                    for f in fields
                ],
                show_legend=True,
                legend_display="top",
                x_axis_val="timestamp",
            ),
        )

    side = fl.SplitContainer(
        direction="column",
        items=[
            fl.SplitItem(content=plot("coverage (m²)", "coverage_m2")),
            fl.SplitItem(content=plot("connectivity", "connected_fraction", "min_degree")),
            fl.SplitItem(
                content=fl.RawMessagesPanel(
                    title="robot 1",
                    config=fl.RawMessagesConfig(topic_path="/robot/1/telemetry"),
                )
            ),
        ],
    )
    return fl.Layout(
        content=fl.SplitContainer(
            direction="row",
            items=[fl.SplitItem(proportion=2, content=scene), fl.SplitItem(content=side)],
        )
    )


def layout_json() -> str:
    return json.dumps(json.loads(layout().to_json()), indent=2) + "\n"


if __name__ == "__main__":
    print(layout_json(), end="")
