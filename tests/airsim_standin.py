"""A stand-in AirSim RPC server, for tests only: real msgpack-RPC over TCP on 127.0.0.1, serving
the calls `sim_bridge.airsim_bridge` makes, with our CPU renderer and scene as the world.

It keeps one vehicle pose (NED, as AirSim does), renders the Scene camera there (BGR or RGB bytes,
as builds differ), reports collisions from the scene, and integrates moveByVelocityBodyFrame.
`fault` makes it misbehave: "empty_image", "wrong_size", "error" (an error answer), "stall"
(no answer: the client times out). `stop()` / `start()` simulate a server restart.
"""
from __future__ import annotations

import math
import socket
import threading
from typing import Any

import msgpack
import numpy as np

from msg_adapters.airsim import pose_from_airsim, pose_to_airsim, rgb_to_scene
from msg_adapters.frames import frd_to_flu, yaw_rate_frd_to_flu
from sim_bridge.render import Camera, Renderer
from sim_bridge.uav import UAV, UAVState
from sim_bridge.world import Scene


class StandInAirSim:
    def __init__(self, scene: Scene, camera: Camera, channel_order: str = "bgr", radius: float = 1.0) -> None:
        self.renderer = Renderer(scene, camera)
        self.scene = scene
        self.channel_order = channel_order
        self.radius = radius
        self.position = (0.0, 0.0, 0.0)  # ENU, as the scene's
        self.yaw = 0.0
        self.collided = False
        self.fault = ""
        self.calls: list[str] = []
        self._lock = threading.Lock()
        self._server: socket.socket | None = None
        self._connections: list[socket.socket] = []
        self.port = 0

    # ---------------------------------------------------------------- server

    def start(self, port: int = 0) -> int:
        self._server = socket.create_server(("127.0.0.1", port or self.port))
        self.port = self._server.getsockname()[1]
        threading.Thread(target=self._accept, args=(self._server,), daemon=True).start()
        return self.port

    def reset(self) -> None:
        """A fresh vehicle, as when AerialVLN's server loads a scene."""
        self.position, self.yaw, self.collided = (0.0, 0.0, 0.0), 0.0, False
        self.calls.clear()

    def stop(self) -> None:
        """Close the port and every connection, as a server process that exits does."""
        if self._server is not None:
            try:  # wakes the thread blocked in accept(); close() alone leaves the port listening
                self._server.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass
            self._server.close()
            self._server = None
        for conn in self._connections:
            try:
                conn.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass
            conn.close()
        self._connections.clear()

    def _accept(self, server: socket.socket) -> None:
        while True:
            try:
                conn, _ = server.accept()
            except OSError:
                return
            self._connections.append(conn)
            threading.Thread(target=self._serve, args=(conn, server), daemon=True).start()

    def _serve(self, conn: socket.socket, server: socket.socket) -> None:
        unpacker = msgpack.Unpacker(raw=False)
        with conn:
            while server.fileno() != -1:
                try:
                    chunk = conn.recv(1 << 16)
                except OSError:
                    return
                if not chunk:
                    return
                unpacker.feed(chunk)
                for kind, msgid, method, params in unpacker:
                    if self.fault == "stall":
                        continue
                    try:
                        error, result = None, self.handle(method, params)
                    except Exception as exc:  # noqa: BLE001 - reported to the client as AirSim does
                        error, result = f"{type(exc).__name__}: {exc}", None
                    try:
                        conn.sendall(msgpack.packb([1, msgid, error, result], use_bin_type=True))
                    except OSError:
                        return

    # ---------------------------------------------------------------- the API

    def handle(self, method: str, params: list) -> Any:
        with self._lock:
            self.calls.append(method)
            if self.fault == "error":
                raise RuntimeError("vehicle 'Drone_1' not found")
            if method in ("ping", "enableApiControl", "armDisarm"):
                return True
            if method == "simSetVehiclePose":
                previous = self.position
                self.position, self.yaw = pose_from_airsim(params[0])
                # A short move (one primitive, one physics tick) is swept like our UAV's; a long one
                # is a placement at an episode start.
                swept = math.dist(previous, self.position) <= 20.0
                self.collided = self.collided or (self.scene.segment_collides(previous, self.position, self.radius)
                                                  if swept else self.scene.collides(self.position, self.radius))
                return None
            if method == "simGetVehiclePose":
                return pose_to_airsim(self.position, self.yaw)
            if method == "simGetCollisionInfo":
                return {"has_collided": self.collided, "object_name": "", "penetration_depth": 0.0}
            if method == "simGetImages":
                rgb = self.renderer.render(np.array(self.position), self.yaw)
                response = rgb_to_scene(rgb, self.channel_order)
                if self.fault == "empty_image":
                    response.update(image_data_uint8=b"", width=0, height=0)
                elif self.fault == "wrong_size":
                    response["image_data_uint8"] = response["image_data_uint8"][:-7]
                return [response]
            if method == "moveByVelocityBodyFrame":
                vx, vy, vz, duration, _, yaw_mode, _ = params
                uav = UAV(self.scene, UAVState(np.array(self.position), self.yaw), self.radius)
                self.collided |= uav.integrate(frd_to_flu((vx, vy, vz)),
                                               yaw_rate_frd_to_flu(math.radians(yaw_mode["yaw_or_rate"])), duration / 2)
                self.position, self.yaw = tuple(float(v) for v in uav.state.position), uav.state.yaw
                return None
            raise RuntimeError(f"the stand-in does not serve {method}")
