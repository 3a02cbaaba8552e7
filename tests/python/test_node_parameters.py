"""The node's parameters as `ros2 param list/get/describe/set` see them: rclpy calls the node's
rcl_interfaces services, which answer from the node's declarations (src/ros/params/mod.rs). A set
of a live parameter changes the next answer at once and is announced on /parameter_events; a bad
value, or one read at start-up, is refused with the reason and changes nothing; an atomic set
changes all or none."""

from __future__ import annotations

import threading

CONNECT_TIMEOUT_S = 60.0
CALL_TIMEOUT_S = 20.0


def _call(node, srv_type, service: str, request):
    client = node.create_client(srv_type, service)
    assert client.wait_for_service(timeout_sec=CONNECT_TIMEOUT_S), f"{service} never appeared"
    done = threading.Event()
    future = client.call_async(request)
    future.add_done_callback(lambda _: done.set())
    assert done.wait(CALL_TIMEOUT_S), f"{service}: no response"
    return future.result()


def test_parameters_are_described_and_listed_and_those_read_at_start_up_refuse_set(
        start_node, client_factory, default_model):
    from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
    from rcl_interfaces.srv import DescribeParameters, GetParameters, ListParameters, SetParameters
    node = start_node({"num_samples": 5}, ros_args=["-r", "__ns:=/robot"])
    client = client_factory(namespace="/robot")
    client.wait_for_node(CONNECT_TIMEOUT_S, node)
    target = "/robot/grasp_pose_gen"

    names = _call(client.node, ListParameters, f"{target}/list_parameters", ListParameters.Request()).result.names
    assert {"model_path", "num_samples", "oversample", "input_convention", "use_sim_time"} <= set(names)

    got = _call(client.node, GetParameters, f"{target}/get_parameters",
                GetParameters.Request(names=["num_samples", "input_convention"])).values
    assert got[0].type == ParameterType.PARAMETER_INTEGER and got[0].integer_value == 5
    assert got[1].string_value == "opengl"

    described = _call(client.node, DescribeParameters, f"{target}/describe_parameters",
                      DescribeParameters.Request(names=["num_samples", "sync_timeout"])).descriptors
    assert described[0].description.startswith("Grasps generated per input")
    assert not described[0].read_only and described[0].type == ParameterType.PARAMETER_INTEGER
    assert (described[0].integer_range[0].from_value, described[0].integer_range[0].to_value) == (1, 1024)
    assert "> 0" in described[1].additional_constraints

    change = Parameter(name="queue_size",
                       value=ParameterValue(type=ParameterType.PARAMETER_INTEGER, integer_value=3))
    result = _call(client.node, SetParameters, f"{target}/set_parameters",
                   SetParameters.Request(parameters=[change])).results[0]
    assert not result.successful and "start-up" in result.reason
    client.close()
    assert node.stop() == 0


def _value(type_name: str, **fields):
    from rcl_interfaces.msg import ParameterType, ParameterValue
    return ParameterValue(type=getattr(ParameterType, f"PARAMETER_{type_name}"), **fields)


def _param(name: str, value):
    from rcl_interfaces.msg import Parameter
    return Parameter(name=name, value=value)


def _get(node, target: str, names: list[str]):
    from rcl_interfaces.srv import GetParameters
    return _call(node, GetParameters, f"{target}/get_parameters", GetParameters.Request(names=names)).values


def _answer(planner, frames, stamp_ns: int):
    from grasp_harness.planner import frames_detection_array
    return planner.publish_until_answered(frames_detection_array(frames, stamp_ns), CALL_TIMEOUT_S)


class _ParameterEvents:
    def __init__(self, node):
        from rcl_interfaces.msg import ParameterEvent
        self._cond = threading.Condition()
        self.events = []
        node.create_subscription(ParameterEvent, "/parameter_events", self._on_event, 10)

    def _on_event(self, msg) -> None:
        with self._cond:
            self.events.append(msg)
            self._cond.notify_all()

    def wait_for_change(self, node_fqn: str, name: str, timeout_s: float = CALL_TIMEOUT_S):
        def found():
            return next((p for e in self.events if e.node == node_fqn
                         for p in e.changed_parameters if p.name == name), None)
        with self._cond:
            self._cond.wait_for(lambda: found() is not None, timeout_s)
            return found()


def test_set_changes_the_next_answer_at_once_and_is_announced(start_node, planner_factory,
                                                               ho3d_mini_frames):
    from grasp_harness.env import wait_until
    from rcl_interfaces.srv import SetParameters
    node = start_node({"num_samples": 4})
    planner = planner_factory()
    events = _ParameterEvents(planner.node)
    assert wait_until(lambda: planner.connected() or not node.alive(), CONNECT_TIMEOUT_S), node.log_text()
    target = "/grasp_pose_gen"
    before = _answer(planner, ho3d_mini_frames[:1], 60_000_000_000)
    assert before is not None, node.log_text()
    assert len(before.objects[0].grasps) == 4

    result = _call(planner.node, SetParameters, f"{target}/set_parameters",
                   SetParameters.Request(parameters=[_param("num_samples", _value("INTEGER", integer_value=2))]))
    assert result.results[0].successful, result.results[0].reason
    assert _get(planner.node, target, ["num_samples"])[0].integer_value == 2
    after = _answer(planner, ho3d_mini_frames[:1], 61_000_000_000)
    assert after is not None, node.log_text()
    assert len(after.objects[0].grasps) == 2
    announced = events.wait_for_change(target, "num_samples")
    assert announced is not None and announced.value.integer_value == 2
    assert "parameters set: num_samples" in node.log_text()
    assert node.stop() == 0


def test_a_bad_value_changes_nothing_and_an_atomic_set_changes_all_or_none(start_node, client_factory):
    from rcl_interfaces.srv import SetParameters, SetParametersAtomically
    node = start_node({"num_samples": 4})
    client = client_factory()
    client.wait_for_node(CONNECT_TIMEOUT_S, node)
    target = "/grasp_pose_gen"

    def set_one(name, value):
        return _call(client.node, SetParameters, f"{target}/set_parameters",
                     SetParameters.Request(parameters=[_param(name, value)])).results[0]

    refused = set_one("num_samples", _value("INTEGER", integer_value=0))
    assert not refused.successful and "num_samples" in refused.reason, refused.reason
    refused = set_one("approach_max_angle", _value("DOUBLE", double_value=0.0))
    assert not refused.successful and "approach_max_angle" in refused.reason, refused.reason
    refused = set_one("min_score", _value("STRING", string_value="high"))
    assert not refused.successful and "min_score" in refused.reason, refused.reason

    def set_all(*params):
        return _call(client.node, SetParametersAtomically, f"{target}/set_parameters_atomically",
                     SetParametersAtomically.Request(parameters=list(params))).result

    both = [_param("num_samples", _value("INTEGER", integer_value=2))]
    result = set_all(*both, _param("queue_size", _value("INTEGER", integer_value=3)))
    assert not result.successful and "queue_size" in result.reason, result.reason
    got = _get(client.node, target, ["num_samples", "min_score", "queue_size"])
    assert [got[0].integer_value, got[1].double_value, got[2].integer_value] == [4, 0.0, 64]

    result = set_all(*both, _param("min_score", _value("DOUBLE", double_value=0.25)))
    assert result.successful, result.reason
    got = _get(client.node, target, ["num_samples", "min_score"])
    assert [got[0].integer_value, got[1].double_value] == [2, 0.25]
    client.close()
    assert node.stop() == 0
