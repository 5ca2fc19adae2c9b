"""The operator GUI served to a browser (``sonoptic serve``).

Layers: :mod:`~sonoptic.app.source` (the one link to the sensors: live rig, simulated by
default, or a replay), :mod:`~sonoptic.app.views` (the panes), :mod:`~sonoptic.app.engine`
(render thread, metrics, commands), :mod:`~sonoptic.app.hub` (latest-frame handoff),
:mod:`~sonoptic.app.security` and :mod:`~sonoptic.app.server` (Starlette routes).
"""

__all__: list[str] = []
