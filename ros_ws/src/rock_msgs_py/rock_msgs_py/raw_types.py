"""Message types for raw (serialised CDR) publishers and subscriptions, without the Python message modules.

A node that only passes CDR bytes through (``create_subscription(..., raw=True)``, ``publish(bytes)``: the
recorder, the player, the topic monitor) needs from a message type only its C type support, which rmw uses
to match and (de)serialise.  Importing the rosidl Python class for it costs much more: ``pkg.msg`` imports
every message module of the package, and a module with a fixed-size numeric array (``Imu``, ``CameraInfo``,
``PoseWithCovariance``...) imports numpy (~15 MB of RSS and ~90 modules per process).

:func:`raw_message_type` returns a stand-in class carrying the same four capsules rclpy checks
(``_TYPE_SUPPORT``, ``_CREATE_ROS_MESSAGE``, ``_CONVERT_FROM_PY``, ``_CONVERT_TO_PY``, ``_DESTROY_ROS_MESSAGE``
on its metaclass, as rosidl's generated classes have them), taken from the package's
``<pkg>_s__rosidl_typesupport_c`` extension: rclpy and rmw then create the same endpoint (type name, type
hash, QoS) as with the generated class.  The stand-in cannot be instantiated, so a non-raw use of it fails
loudly (``TypeError``) instead of converting anything.

This module imports no rclpy: it is used by nodes, never by algorithm modules.
"""

from __future__ import annotations

import functools
import re
from typing import Any

_NAME_RE = re.compile(r"^([A-Za-z_][A-Za-z0-9_]*)/(?:msg/)?([A-Z][A-Za-z0-9]*)$")


def _snake(name: str) -> str:
    """rosidl's C name of a message (``PoseWithCovarianceStamped`` -> ``pose_with_covariance_stamped``)."""
    return re.sub(r"(?<=[a-z0-9])([A-Z])|(?<=[A-Z])([A-Z])(?=[a-z])", r"_\1\2", name).lower()


def split_type_name(type_name: str) -> tuple[str, str]:
    """``sensor_msgs/msg/Image`` (or ``sensor_msgs/Image``) -> ``("sensor_msgs", "Image")``."""
    m = _NAME_RE.match(type_name.strip().strip("/"))
    if m is None:
        raise ValueError(f"message type {type_name!r} is not of the form 'pkg/msg/Type'")
    return m.group(1), m.group(2)


class _RawMessage:
    """Base of the stand-in classes: never instantiated (raw endpoints never build a message)."""

    __slots__ = ()
    _type_name = ""

    def __new__(cls, *args: Any, **kwargs: Any) -> _RawMessage:
        raise TypeError(
            f"{cls._type_name} from rock_msgs_py.raw_types carries only the type support for raw (CDR bytes) "
            "endpoints; import the rosidl class to build messages"
        )


@functools.cache
def raw_message_type(type_name: str) -> type:
    """The stand-in class of ``type_name`` (``pkg/msg/Type``) for raw endpoints; ``ImportError`` when the
    package's C type support is not installed, ``AttributeError`` when it has no such message."""
    from rosidl_generator_py import import_type_support

    pkg, name = split_type_name(type_name)
    try:
        module = import_type_support(pkg)
    except Exception as exc:  # rosidl's UnsupportedTypeSupport
        raise ImportError(f"no C type support for {pkg} ({exc})") from exc
    c_name = _snake(name)
    capsules = {
        "_TYPE_SUPPORT": getattr(module, f"type_support_msg__msg__{c_name}"),
        "_CREATE_ROS_MESSAGE": getattr(module, f"create_ros_message_msg__msg__{c_name}"),
        "_CONVERT_FROM_PY": getattr(module, f"convert_from_py_msg__msg__{c_name}"),
        "_CONVERT_TO_PY": getattr(module, f"convert_to_py_msg__msg__{c_name}"),
        "_DESTROY_ROS_MESSAGE": getattr(module, f"destroy_ros_message_msg__msg__{c_name}"),
    }

    def import_type_support_(cls: type) -> None:
        """Nothing to import: the capsules are set (rclpy calls this only when ``_TYPE_SUPPORT`` is None)."""

    meta = type(f"Metaclass_{name}", (type,), {**capsules, "__import_type_support__": import_type_support_})
    cls: type = meta(name, (_RawMessage,), {"__slots__": (), "_type_name": f"{pkg}/msg/{name}", "__module__": pkg})
    return cls
