"""A minimal msgpack-RPC client for an AirSim server (AerialVLN / OpenFly / Colosseum builds).

msgpack-RPC over TCP: a request is [0, msgid, method, params], the answer [1, msgid, error,
result]. Speaking it directly (msgpack is the only dependency, `pip install .[airsim]`) avoids
the `airsim` package, which does not import on Python 3.11, and the API drift of its forks: the
handful of calls the bridge makes are written out here with AirSim's own argument order.

Every failure is an `AirSimError` that says what to do: connection refused (start the
simulator), a timeout (the server is stuck or busy), an error answer, a closed connection. The
socket is dropped on any failure and reopened by the next call, so a restarted server is picked
up again without restarting the bridge.
"""
from __future__ import annotations

import itertools
import socket
from typing import Any

import msgpack

from msg_adapters.airsim import pose_to_airsim, scene_request
from sim_bridge.env import EnvError


class AirSimError(EnvError):
    """An AirSim call that did not give an answer; the message names the fix."""


class AirSimClient:
    """Blocking calls to the AirSim RPC server at host:port (one connection, reopened as needed)."""

    def __init__(self, host: str = "127.0.0.1", port: int = 41451, timeout: float = 2.0) -> None:
        self.address = (host, int(port))
        self.timeout = float(timeout)
        self._sock: socket.socket | None = None
        self._unpacker = msgpack.Unpacker(raw=False)
        self._ids = itertools.count(1)

    def _connect(self) -> socket.socket:
        if self._sock is None:
            host, port = self.address
            try:
                self._sock = socket.create_connection(self.address, timeout=self.timeout)
            except ConnectionRefusedError:
                raise AirSimError(f"connection refused by {host}:{port}: start the AirSim / AerialVLN simulator "
                                  "(its settings.json sets the port, 41451 by default)") from None
            except OSError as exc:
                raise AirSimError(f"cannot reach AirSim at {host}:{port}: {exc}") from None
            self._sock.settimeout(self.timeout)
            self._unpacker = msgpack.Unpacker(raw=False)
        return self._sock

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None

    def call(self, method: str, *params: Any) -> Any:
        """The result of `method(*params)`, or AirSimError."""
        msgid = next(self._ids)
        sock = self._connect()
        try:
            sock.sendall(msgpack.packb([0, msgid, method, list(params)], use_bin_type=True))
            while True:
                for message in self._unpacker:
                    if isinstance(message, list) and len(message) == 4 and message[0] == 1 and message[1] == msgid:
                        _, _, error, result = message
                        if error is not None:
                            raise AirSimError(f"AirSim {method} failed: {error}")
                        return result
                chunk = sock.recv(1 << 20)
                if not chunk:
                    raise AirSimError(f"AirSim closed the connection during {method} (server restarting?)")
                self._unpacker.feed(chunk)
        except socket.timeout:
            self.close()
            raise AirSimError(f"AirSim {method} timed out after {self.timeout:g} s (server busy or paused?)") from None
        except AirSimError:
            self.close()
            raise
        except (OSError, ValueError, msgpack.ExtraData) as exc:
            self.close()
            raise AirSimError(f"AirSim {method}: {type(exc).__name__}: {exc}") from None

    # ---------------------------------------------------------------- the calls the bridge makes

    def ping(self) -> bool:
        return bool(self.call("ping"))

    def take_control(self, vehicle: str) -> None:
        self.call("enableApiControl", True, vehicle)
        self.call("armDisarm", True, vehicle)

    def scene_image(self, camera: str, vehicle: str) -> Any:
        """The ImageResponse map of one uncompressed Scene image (`msg_adapters.airsim.scene_to_rgb`)."""
        responses = self.call("simGetImages", [scene_request(camera)], vehicle)
        if not isinstance(responses, list) or len(responses) != 1:
            raise AirSimError(f"simGetImages answered {type(responses).__name__} instead of one image response")
        return responses[0]

    def pose(self, vehicle: str) -> Any:
        return self.call("simGetVehiclePose", vehicle)

    def set_pose(self, position_enu: tuple[float, float, float], yaw_enu: float, vehicle: str) -> None:
        """Teleport (AerialVLN's evaluation): ignore_collision, collisions are read separately."""
        self.call("simSetVehiclePose", pose_to_airsim(position_enu, yaw_enu), True, vehicle)

    def collided(self, vehicle: str) -> bool:
        info = self.call("simGetCollisionInfo", vehicle)
        if not isinstance(info, dict) or "has_collided" not in info:
            raise AirSimError(f"simGetCollisionInfo answered {info!r:.80}")
        return bool(info["has_collided"])

    def move_body_velocity(self, v_frd: tuple[float, float, float], yaw_rate_deg_cw: float, duration: float,
                           vehicle: str) -> None:
        """moveByVelocityBodyFrameAsync: FRD m/s, yaw rate in deg/s (clockwise +), for `duration` s."""
        vx, vy, vz = (float(v) for v in v_frd)
        self.call("moveByVelocityBodyFrame", vx, vy, vz, float(duration), 1,  # 1: MaxDegreeOfFreedom
                  {"is_rate": True, "yaw_or_rate": float(yaw_rate_deg_cw)}, vehicle)
