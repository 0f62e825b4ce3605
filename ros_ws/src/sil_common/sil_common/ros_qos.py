"""contract.QoS descriptions <-> rclpy QoSProfile (the one place rclpy QoS objects are built)."""
from __future__ import annotations

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from sil_common.contract import TOPICS, QoS

_RELIABILITY = {"reliable": ReliabilityPolicy.RELIABLE,
                "best_effort": ReliabilityPolicy.BEST_EFFORT}
_DURABILITY = {"volatile": DurabilityPolicy.VOLATILE,
               "transient_local": DurabilityPolicy.TRANSIENT_LOCAL}


def to_qos_profile(qos: QoS) -> QoSProfile:
    if not isinstance(qos, QoS):
        raise TypeError(f"expected sil_common.contract.QoS, got {type(qos).__name__}")
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=qos.depth,
                      reliability=_RELIABILITY[qos.reliability],
                      durability=_DURABILITY[qos.durability])


def topic_qos(key: str) -> QoSProfile:
    """QoS profile of a contract topic by its key in contract.TOPICS (e.g. "color_image")."""
    try:
        return to_qos_profile(TOPICS[key].qos)
    except KeyError:
        raise ValueError(f"unknown contract topic {key!r}; expected one of "
                         f"{', '.join(TOPICS)}") from None


def describe_qos(profile: QoSProfile) -> str:
    """One-line readable form, e.g. 'reliable, volatile, keep_last(10)'."""
    text = f"{profile.reliability.name.lower()}, {profile.durability.name.lower()}"
    # DDS discovery does not carry history/depth, so remote endpoints report UNKNOWN.
    if profile.history == HistoryPolicy.KEEP_LAST:
        text += f", keep_last({profile.depth})"
    elif profile.history == HistoryPolicy.KEEP_ALL:
        text += ", keep_all"
    return text


def compatible_subscription_qos(publisher_profiles, depth: int = 10) -> QoSProfile:
    """A subscription QoS that matches every given publisher and loses as little as possible.

    Reliable/transient_local only when all publishers offer it (a reliable subscription does
    not match a best-effort publisher), as ros2cli's echo does.
    """
    pubs = list(publisher_profiles)
    reliable = bool(pubs) and all(p.reliability == ReliabilityPolicy.RELIABLE for p in pubs)
    latched = bool(pubs) and all(p.durability == DurabilityPolicy.TRANSIENT_LOCAL for p in pubs)
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST, depth=depth,
        reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE)
