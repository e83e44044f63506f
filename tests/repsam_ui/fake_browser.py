"""A minimal viser client over the real websocket: registers as a client, drains what the server sends, and
sends the same messages a browser would (GUI updates, scene clicks, node clicks, rectangle selections)."""

from __future__ import annotations

import threading

import msgspec
import viser
from websockets.sync.client import connect


class FakeBrowser:
    def __init__(self, port: int, *, width: int = 640, height: int = 480) -> None:
        self.ws = connect(f"ws://127.0.0.1:{port}", subprotocols=[f"viser-v{viser.__version__}"], max_size=None)
        self.received = 0
        self._stop = threading.Event()
        self._send_lock = threading.Lock()
        self._thread = threading.Thread(target=self._drain, daemon=True)
        self._thread.start()
        self.send({"type": "ViewerCameraMessage", "wxyz": [1.0, 0.0, 0.0, 0.0], "position": [0.0, 0.0, -1.0],
                   "fov": 1.0, "near": 0.01, "far": 100.0, "image_height": height, "image_width": width,
                   "look_at": [0.0, 0.0, 0.0], "up_direction": [0.0, 0.0, 1.0]})

    def set_camera(self, wxyz, position, *, fov: float, width: int, height: int, look_at=(0.0, 1.0, 0.0)) -> None:
        """Report a viewer camera (R_world_cam as wxyz, OpenCV axes; vertical fov in radians)."""
        self.send({"type": "ViewerCameraMessage", "wxyz": list(map(float, wxyz)),
                   "position": list(map(float, position)), "fov": float(fov), "near": 0.01, "far": 100.0,
                   "image_height": int(height), "image_width": int(width), "look_at": list(map(float, look_at)),
                   "up_direction": [0.0, 0.0, 1.0]})

    def _drain(self) -> None:
        while not self._stop.is_set():
            try:
                self.ws.recv(timeout=0.2)
                self.received += 1
            except TimeoutError:
                continue
            except Exception:  # noqa: BLE001 - closed
                return

    def send(self, msg: dict) -> None:
        with self._send_lock:
            self.ws.send(msgspec.msgpack.encode(msg))

    def set_value(self, handle, value) -> None:
        """What the browser sends when a person changes an input (or clicks a button: value True)."""
        self.send({"type": "GuiUpdateMessage", "uuid": handle._impl.uuid, "updates": {"value": value}})

    def click_scene(self, origin, direction, *, modifier: str | None = None) -> None:
        self.send({"type": "ScenePointerMessage", "event_type": "click", "ray_origin": list(map(float, origin)),
                   "ray_direction": list(map(float, direction)), "screen_pos": [[0.5, 0.5]], "modifier": modifier})

    def click_node(self, name: str, owner: str, origin, direction, *, modifier: str | None = None) -> None:
        self.send({"type": "SceneNodeClickMessage", "name": name, "instance_index": None,
                   "ray_origin": list(map(float, origin)), "ray_direction": list(map(float, direction)),
                   "screen_pos": [0.5, 0.5], "modifier": modifier, "owner": owner})

    def rect_select(self, screen_min, screen_max, *, modifier: str = "shift") -> None:
        self.send({"type": "ScenePointerMessage", "event_type": "rect-select", "ray_origin": None,
                   "ray_direction": None, "screen_pos": [list(screen_min), list(screen_max)], "modifier": modifier})

    def close(self) -> None:
        self._stop.set()
        try:
            self.ws.close()
        except Exception:  # noqa: BLE001
            pass
        self._thread.join(timeout=2)
