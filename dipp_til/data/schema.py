"""WOMD `Scenario` protobuf schema, built at runtime with protobuf's descriptor API (docs/ARCHITECTURE.md).

No `.proto` file and no waymo-open-dataset package: the messages below are declared as data, turned
into a `FileDescriptorProto` (proto2) and registered in a private `DescriptorPool`, so they can never
clash with a real `waymo.open_dataset` installation. Field numbers and wire types are those of the
public WOMD format, so real WOMD records parse and records written here parse in Waymo's tools.
Enums are declared as `int32` fields (same varint wire encoding; unknown enum values survive).
Fields WOMD has but we do not declare (e.g. lidar data) are kept as unknown fields and re-serialised.
"""

from __future__ import annotations

from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

PACKAGE = "dipp_til.womd_schema"

_F = descriptor_pb2.FieldDescriptorProto
_OPT, _REP = _F.LABEL_OPTIONAL, _F.LABEL_REPEATED
_SCALARS = {
    "double": _F.TYPE_DOUBLE,
    "float": _F.TYPE_FLOAT,
    "int32": _F.TYPE_INT32,
    "int64": _F.TYPE_INT64,
    "bool": _F.TYPE_BOOL,
    "string": _F.TYPE_STRING,
}

# message name -> [(field name, number, type, repeated, extra)]; extra: "packed" or ("oneof", name)
_MESSAGES: dict[str, list[tuple]] = {
    "MapPoint": [("x", 1, "double", False), ("y", 2, "double", False), ("z", 3, "double", False)],
    "BoundarySegment": [
        ("lane_start_index", 1, "int32", False),
        ("lane_end_index", 2, "int32", False),
        ("boundary_feature_id", 3, "int64", False),
        ("boundary_type", 4, "int32", False),  # RoadLine.RoadLineType
    ],
    "LaneNeighbor": [
        ("feature_id", 1, "int64", False),
        ("self_start_index", 2, "int32", False),
        ("self_end_index", 3, "int32", False),
        ("neighbor_start_index", 4, "int32", False),
        ("neighbor_end_index", 5, "int32", False),
        ("boundaries", 6, "BoundarySegment", True),
    ],
    "LaneCenter": [
        ("speed_limit_mph", 1, "double", False),
        ("type", 2, "int32", False),  # LaneType: 0 undefined, 1 freeway, 2 surface street, 3 bike lane
        ("interpolating", 3, "bool", False),
        ("polyline", 8, "MapPoint", True),
        ("entry_lanes", 9, "int64", True, "packed"),
        ("exit_lanes", 10, "int64", True, "packed"),
        ("left_neighbors", 11, "LaneNeighbor", True),
        ("right_neighbors", 12, "LaneNeighbor", True),
        ("left_boundaries", 13, "BoundarySegment", True),
        ("right_boundaries", 14, "BoundarySegment", True),
    ],
    "RoadLine": [("type", 1, "int32", False), ("polyline", 2, "MapPoint", True)],
    "RoadEdge": [("type", 1, "int32", False), ("polyline", 2, "MapPoint", True)],
    "StopSign": [("lane", 1, "int64", True), ("position", 2, "MapPoint", False)],
    "Crosswalk": [("polygon", 1, "MapPoint", True)],
    "SpeedBump": [("polygon", 1, "MapPoint", True)],
    "Driveway": [("polygon", 1, "MapPoint", True)],
    "MapFeature": [
        ("id", 1, "int64", False),
        ("lane", 3, "LaneCenter", False, ("oneof", "feature_data")),
        ("road_line", 4, "RoadLine", False, ("oneof", "feature_data")),
        ("road_edge", 5, "RoadEdge", False, ("oneof", "feature_data")),
        ("stop_sign", 7, "StopSign", False, ("oneof", "feature_data")),
        ("crosswalk", 8, "Crosswalk", False, ("oneof", "feature_data")),
        ("speed_bump", 9, "SpeedBump", False, ("oneof", "feature_data")),
        ("driveway", 10, "Driveway", False, ("oneof", "feature_data")),
    ],
    "TrafficSignalLaneState": [
        ("lane", 1, "int64", False),
        # State: 0 unknown, 1..3 arrow stop/caution/go, 4..6 stop/caution/go, 7..8 flashing stop/caution
        ("state", 2, "int32", False),
        ("stop_point", 3, "MapPoint", False),
    ],
    "DynamicMapState": [("lane_states", 1, "TrafficSignalLaneState", True)],
    "ObjectState": [
        ("center_x", 2, "double", False),
        ("center_y", 3, "double", False),
        ("center_z", 4, "double", False),
        ("length", 5, "float", False),
        ("width", 6, "float", False),
        ("height", 7, "float", False),
        ("heading", 8, "float", False),
        ("velocity_x", 9, "float", False),
        ("velocity_y", 10, "float", False),
        ("valid", 11, "bool", False),
    ],
    "Track": [
        ("id", 1, "int32", False),
        ("object_type", 2, "int32", False),  # types.ObjectType
        ("states", 3, "ObjectState", True),
    ],
    "RequiredPrediction": [("track_index", 1, "int32", False), ("difficulty", 2, "int32", False)],
    "Scenario": [
        ("timestamps_seconds", 1, "double", True),
        ("tracks", 2, "Track", True),
        ("objects_of_interest", 4, "int32", True),
        ("scenario_id", 5, "string", False),
        ("sdc_track_index", 6, "int32", False),
        ("dynamic_map_states", 7, "DynamicMapState", True),
        ("map_features", 8, "MapFeature", True),
        ("current_time_index", 10, "int32", False),
        ("tracks_to_predict", 11, "RequiredPrediction", True),
    ],
}


def _file_descriptor() -> descriptor_pb2.FileDescriptorProto:
    """The proto2 file descriptor holding every message of `_MESSAGES`."""
    fd = descriptor_pb2.FileDescriptorProto(
        name="dipp_til/womd_schema.proto", package=PACKAGE, syntax="proto2"
    )
    for msg_name, spec in _MESSAGES.items():
        msg = fd.message_type.add(name=msg_name)
        oneofs: list[str] = []
        for name, number, typ, repeated, *extra in spec:
            field = msg.field.add(name=name, number=number, label=_REP if repeated else _OPT)
            if typ in _SCALARS:
                field.type = _SCALARS[typ]
            else:
                field.type = _F.TYPE_MESSAGE
                field.type_name = f".{PACKAGE}.{typ}"
            if extra and extra[0] == "packed":
                field.options.packed = True
            elif extra:
                oneof_name = extra[0][1]
                if oneof_name not in oneofs:
                    oneofs.append(oneof_name)
                    msg.oneof_decl.add(name=oneof_name)
                field.oneof_index = oneofs.index(oneof_name)
    return fd


_POOL = descriptor_pool.DescriptorPool()
_POOL.Add(_file_descriptor())


def _message_class(name: str) -> type:
    return message_factory.GetMessageClass(_POOL.FindMessageTypeByName(f"{PACKAGE}.{name}"))


MapPoint = _message_class("MapPoint")
BoundarySegment = _message_class("BoundarySegment")
LaneNeighbor = _message_class("LaneNeighbor")
LaneCenter = _message_class("LaneCenter")
RoadLine = _message_class("RoadLine")
RoadEdge = _message_class("RoadEdge")
StopSign = _message_class("StopSign")
Crosswalk = _message_class("Crosswalk")
SpeedBump = _message_class("SpeedBump")
Driveway = _message_class("Driveway")
MapFeature = _message_class("MapFeature")
TrafficSignalLaneState = _message_class("TrafficSignalLaneState")
DynamicMapState = _message_class("DynamicMapState")
ObjectState = _message_class("ObjectState")
Track = _message_class("Track")
RequiredPrediction = _message_class("RequiredPrediction")
Scenario = _message_class("Scenario")

# WOMD TrafficSignalLaneState.State values.
SIGNAL_UNKNOWN = 0
SIGNAL_ARROW_STOP, SIGNAL_ARROW_CAUTION, SIGNAL_ARROW_GO = 1, 2, 3
SIGNAL_STOP, SIGNAL_CAUTION, SIGNAL_GO = 4, 5, 6
SIGNAL_FLASHING_STOP, SIGNAL_FLASHING_CAUTION = 7, 8

__all__ = [
    "PACKAGE",
    "MapPoint",
    "BoundarySegment",
    "LaneNeighbor",
    "LaneCenter",
    "RoadLine",
    "RoadEdge",
    "StopSign",
    "Crosswalk",
    "SpeedBump",
    "Driveway",
    "MapFeature",
    "TrafficSignalLaneState",
    "DynamicMapState",
    "ObjectState",
    "Track",
    "RequiredPrediction",
    "Scenario",
]
