"""RTDE wire format (UR's RTDE guide, protocol version 2): message types, field types, the variables.

A message is ``uint16 size`` (header included) ``uint8 type`` then the payload, big-endian.
Data packages are ``uint8 recipe id`` then the recipe's fields packed in order. The tables
below are the e-series (PolyScope 5) outputs and inputs with the guide's type names; a name not
in them is answered ``NOT_FOUND``, as the controller does.
"""

from __future__ import annotations

import struct

HEADER = struct.Struct(">HB")
PROTOCOL_VERSION = 2

REQUEST_PROTOCOL_VERSION = ord("V")  # 86
GET_URCONTROL_VERSION = ord("v")  # 118
TEXT_MESSAGE = ord("M")  # 77
DATA_PACKAGE = ord("U")  # 85
SETUP_OUTPUTS = ord("O")  # 79
SETUP_INPUTS = ord("I")  # 73
START = ord("S")  # 83
PAUSE = ord("P")  # 80

MESSAGE_NAMES = {REQUEST_PROTOCOL_VERSION: "REQUEST_PROTOCOL_VERSION", GET_URCONTROL_VERSION: "GET_URCONTROL_VERSION",
                 TEXT_MESSAGE: "TEXT_MESSAGE", DATA_PACKAGE: "DATA_PACKAGE", SETUP_OUTPUTS: "SETUP_OUTPUTS",
                 SETUP_INPUTS: "SETUP_INPUTS", START: "START", PAUSE: "PAUSE"}

# text message levels (protocol 2)
EXCEPTION, ERROR, WARNING, INFO = 0, 1, 2, 3

#: type name -> struct format of one value
FORMATS = {"BOOL": "?", "UINT8": "B", "UINT32": "I", "UINT64": "Q", "INT32": "i", "DOUBLE": "d",
           "VECTOR3D": "3d", "VECTOR6D": "6d", "VECTOR6INT32": "6i", "VECTOR6UINT32": "6I"}
SIZES = {name: struct.calcsize(">" + fmt) for name, fmt in FORMATS.items()}
VECTOR = {"VECTOR3D": 3, "VECTOR6D": 6, "VECTOR6INT32": 6, "VECTOR6UINT32": 6}


def _outputs() -> dict[str, str]:
    v6 = ["target_q", "target_qd", "target_qdd", "target_current", "target_moment", "actual_q", "actual_qd",
          "actual_qdd", "actual_current", "actual_current_window", "joint_control_output", "actual_TCP_pose",
          "actual_TCP_speed", "actual_TCP_force", "target_TCP_pose", "target_TCP_speed", "joint_temperatures",
          "actual_joint_voltage", "ft_raw_wrench", "payload_inertia", "actual_current_as_torque", "actual_moment"]
    out = {name: "VECTOR6D" for name in v6}
    for name in ["timestamp", "actual_execution_time", "speed_scaling", "target_speed_fraction", "actual_momentum",
                 "actual_main_voltage", "actual_robot_voltage", "actual_robot_current", "standard_analog_input0",
                 "standard_analog_input1", "standard_analog_output0", "standard_analog_output1", "io_current",
                 "tool_analog_input0", "tool_analog_input1", "tool_output_current", "tool_temperature",
                 "tcp_force_scalar", "payload", "joint_position_deviation_ratio", "collision_detection_ratio"]:
        out[name] = "DOUBLE"
    for name in ["robot_mode", "safety_mode", "safety_status", "tool_output_voltage"]:
        out[name] = "INT32"
    for name in ["runtime_state", "robot_status_bits", "safety_status_bits", "analog_io_types", "tool_mode",
                 "tool_analog_input_types", "output_bit_registers0_to_31", "output_bit_registers32_to_63",
                 "input_bit_registers0_to_31", "input_bit_registers32_to_63", "script_control_line",
                 "euromap67_input_bits", "euromap67_output_bits"]:
        out[name] = "UINT32"
    for name in ["actual_digital_input_bits", "actual_digital_output_bits"]:
        out[name] = "UINT64"
    for name in ["actual_tool_accelerometer", "payload_cog", "elbow_position", "elbow_velocity"]:
        out[name] = "VECTOR3D"
    out["joint_mode"] = "VECTOR6INT32"
    for name in ["tool_output_mode", "tool_digital_output0_mode", "tool_digital_output1_mode"]:
        out[name] = "UINT8"
    for i in range(48):
        out[f"output_int_register_{i}"] = "INT32"
        out[f"output_double_register_{i}"] = "DOUBLE"
        out[f"input_int_register_{i}"] = "INT32"
        out[f"input_double_register_{i}"] = "DOUBLE"
    for i in range(64, 128):
        out[f"output_bit_register_{i}"] = "BOOL"
        out[f"input_bit_register_{i}"] = "BOOL"
    return out


def _inputs() -> dict[str, str]:
    out = {"speed_slider_mask": "UINT32", "speed_slider_fraction": "DOUBLE", "standard_digital_output_mask": "UINT8",
           "standard_digital_output": "UINT8", "configurable_digital_output_mask": "UINT8",
           "configurable_digital_output": "UINT8", "tool_digital_output_mask": "UINT8", "tool_digital_output": "UINT8",
           "standard_analog_output_mask": "UINT8", "standard_analog_output_type": "UINT8",
           "standard_analog_output_0": "DOUBLE", "standard_analog_output_1": "DOUBLE",
           "input_bit_registers0_to_31": "UINT32", "input_bit_registers32_to_63": "UINT32",
           "external_force_torque": "VECTOR6D"}
    for i in range(48):
        out[f"input_int_register_{i}"] = "INT32"
        out[f"input_double_register_{i}"] = "DOUBLE"
    for i in range(64, 128):
        out[f"input_bit_register_{i}"] = "BOOL"
    return out


OUTPUTS = _outputs()
INPUTS = _inputs()


def message(kind: int, payload: bytes = b"") -> bytes:
    return HEADER.pack(HEADER.size + len(payload), kind) + payload


def recipe_struct(types: list[str]) -> struct.Struct:
    """The struct of a data package after its recipe id byte."""
    return struct.Struct(">" + "".join(FORMATS[t] for t in types))


def text_message(text: str, source: str = "dsbench-emulator", level: int = INFO) -> bytes:
    """A controller -> client text message (protocol 2: message, source, warning level)."""
    m, s = text.encode()[:255], source.encode()[:255]
    return message(TEXT_MESSAGE, bytes([len(m)]) + m + bytes([len(s)]) + s + bytes([level]))


def names_of(payload: bytes) -> list[str]:
    """Comma-separated variable names (ur_rtde ends the list with a comma: the empty last name is dropped)."""
    return [n for n in payload.decode("ascii", "replace").split(",") if n != ""]


def flatten(types: list[str], values: tuple) -> list:
    """struct.unpack of a recipe -> one value (scalar or list) per field."""
    out, i = [], 0
    for t in types:
        n = VECTOR.get(t)
        if n is None:
            out.append(values[i])
            i += 1
        else:
            out.append(list(values[i:i + n]))
            i += n
    return out
