"""The mcap_ros2 internals this package relies on (sbc_cli/logs/_ros2compat.py) still work.

A failure names what changed in the installed mcap_ros2; adapt ``_ros2compat`` to it.
"""

from __future__ import annotations

from sbc_cli.logs import ROS2_MSGDEFS
from sbc_cli.logs._ros2compat import cdr_encoder, flat_layout, internals_problems, library_identifier


def test_mcap_ros2_internals_are_as_expected():
    problems = internals_problems()
    assert not problems, "mcap_ros2 changed: " + "; ".join(problems)


def test_standard_layouts_parse_and_encode_as_mcap_ros2_writer():
    import io

    from mcap.reader import make_reader
    from mcap_ros2.writer import Writer

    for type_name, msgdef in ROS2_MSGDEFS.items():
        layout = flat_layout(type_name, msgdef)
        if type_name in ("geometry_msgs/msg/PoseArray", "tf2_msgs/msg/TFMessage"):  # arrays: no fixed layout
            assert layout is None
        else:  # a header first, or the unstamped Twist and px4_msgs types
            assert layout and layout[0][0] in ("header.stamp.sec", "linear.x", "timestamp"), type_name
        f = io.BytesIO()
        w = Writer(f)
        schema = w.register_msgdef(type_name, msgdef)
        w.write_message("/t", schema, {}, log_time=0)
        w.finish()
        f.seek(0)
        reader = make_reader(f)
        ((_, _, message),) = reader.iter_messages()
        assert cdr_encoder(type_name, msgdef)({}) == message.data, type_name
        assert reader.get_header().library == library_identifier()
