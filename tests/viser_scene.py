"""The scene nodes a viser server holds, for the dashboard tests.

viser (1.1) has no public way to list a scene's nodes, so this one function reads its registry
(``SceneApi._handle_from_node_name``): a viser release that renames it fails here, in one place
and with a message that says so, not in every dashboard test.
"""

from __future__ import annotations


def scene_node_names(server) -> set[str]:
    """Names of every node in ``server``'s scene (e.g. ``"/navigation/plan"``)."""
    try:
        registry = server.scene._handle_from_node_name
    except AttributeError as e:
        raise AssertionError(
            "viser's scene no longer has _handle_from_node_name: update tests/viser_scene.py"
        ) from e
    return set(registry)
