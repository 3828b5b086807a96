"""The parts of a fake Universal Robots driver that rclpy cannot speak from
PyPI: the controller manager's services (`controller_manager_msgs`) and the
robot and safety modes (`ur_dashboard_msgs`), on Python Cyclone DDS with IDL
types under the ROS 2 DDS names.

Written from the message definitions (ros2_control's
`controller_manager_msgs`, Jazzy layout; the UR driver's
`ur_dashboard_msgs`) and from how ros2_control answers:

- `list_controllers` lists every loaded controller with its state and the
  interfaces it claims;
- `switch_controller` with STRICT switches all or nothing: every controller
  to deactivate must be active, every one to activate loaded and inactive,
  and no two active controllers may claim one command interface.

Here, services follow rmw_cyclonedds_cpp's mapping (`rq/<service>Request`,
`rr/<service>Reply`, a request header of the client's id and sequence number
before the fields, echoed in the reply), which is the mapping Tandem must be
configured with (`[ros] rmw = "rmw_cyclonedds_cpp"`). Under Fast DDS's
mapping the peer serves the same controller manager from rclpy instead
(`ros_peer.py --services fastdds`, with types built by scripts/ros-types.sh),
and this participant only publishes the modes. The modes are
published reliable and transient-local, on change, as the driver's
io_and_status_controller does.

Cyclone stays on loopback: the participant uses 127.0.0.1 only, no
multicast, and finds its peers by unicast on the loopback ports.
"""

import os
from dataclasses import dataclass

os.environ.setdefault(
    "CYCLONEDDS_URI",
    "<CycloneDDS><Domain><General><Interfaces><NetworkInterface address='127.0.0.1'/></Interfaces>"
    "<AllowMulticast>false</AllowMulticast></General><Discovery><Peers><Peer address='127.0.0.1'/></Peers>"
    "<ParticipantIndex>auto</ParticipantIndex><MaxAutoParticipantIndex>30</MaxAutoParticipantIndex>"
    "</Discovery></Domain></CycloneDDS>",
)

import cyclonedds.idl.types as types  # noqa: E402
from cyclonedds.core import Policy, Qos  # noqa: E402
from cyclonedds.domain import DomainParticipant  # noqa: E402
from cyclonedds.idl import IdlStruct  # noqa: E402
from cyclonedds.internal import InvalidSample  # noqa: E402
from cyclonedds.pub import DataWriter  # noqa: E402
from cyclonedds.sub import DataReader  # noqa: E402
from cyclonedds.topic import Topic  # noqa: E402


@dataclass
class RobotMode_(IdlStruct, typename="ur_dashboard_msgs::msg::dds_::RobotMode_"):
    mode: types.int8


@dataclass
class SafetyMode_(IdlStruct, typename="ur_dashboard_msgs::msg::dds_::SafetyMode_"):
    mode: types.uint8


@dataclass
class Duration_(IdlStruct, typename="builtin_interfaces::msg::dds_::Duration_"):
    sec: types.int32
    nanosec: types.uint32


@dataclass
class ChainConnection_(IdlStruct, typename="controller_manager_msgs::msg::dds_::ChainConnection_"):
    name: str
    reference_interfaces: types.sequence[str]


@dataclass
class ControllerState_(IdlStruct, typename="controller_manager_msgs::msg::dds_::ControllerState_"):
    name: str
    state: str
    type: str
    is_async: bool
    update_rate: types.uint16
    claimed_interfaces: types.sequence[str]
    required_command_interfaces: types.sequence[str]
    required_state_interfaces: types.sequence[str]
    is_chainable: bool
    is_chained: bool
    exported_state_interfaces: types.sequence[str]
    reference_interfaces: types.sequence[str]
    chain_connections: types.sequence[ChainConnection_]


# The request header rmw_cyclonedds_cpp puts before a service's fields.
@dataclass
class ListControllers_Request_(IdlStruct, typename="controller_manager_msgs::srv::dds_::ListControllers_Request_"):
    client: types.uint64
    seq: types.int64
    structure_needs_at_least_one_member: types.uint8


@dataclass
class ListControllers_Response_(
    IdlStruct, typename="controller_manager_msgs::srv::dds_::ListControllers_Response_"
):
    client: types.uint64
    seq: types.int64
    controller: types.sequence[ControllerState_]


@dataclass
class SwitchController_Request_(
    IdlStruct, typename="controller_manager_msgs::srv::dds_::SwitchController_Request_"
):
    client: types.uint64
    seq: types.int64
    activate_controllers: types.sequence[str]
    deactivate_controllers: types.sequence[str]
    strictness: types.int32
    activate_asap: bool
    timeout: Duration_


@dataclass
class SwitchController_Response_(
    IdlStruct, typename="controller_manager_msgs::srv::dds_::SwitchController_Response_"
):
    client: types.uint64
    seq: types.int64
    ok: bool
    message: str


UR_JOINTS = ["shoulder_pan_joint", "shoulder_lift_joint", "elbow_joint", "wrist_1_joint", "wrist_2_joint", "wrist_3_joint"]
MOTION_CONTROLLERS = {
    "scaled_joint_trajectory_controller": ("ur_controllers/ScaledJointTrajectoryController", "position"),
    "joint_trajectory_controller": ("joint_trajectory_controller/JointTrajectoryController", "position"),
    "forward_velocity_controller": ("velocity_controllers/JointGroupVelocityController", "velocity"),
    "forward_position_controller": ("position_controllers/JointGroupPositionController", "position"),
}
BROADCASTERS = {
    "joint_state_broadcaster": "joint_state_broadcaster/JointStateBroadcaster",
    "speed_scaling_state_broadcaster": "ur_controllers/SpeedScalingStateBroadcaster",
    "force_torque_sensor_broadcaster": "force_torque_sensor_broadcaster/ForceTorqueSensorBroadcaster",
}
STRICT = 2


class ControllerManager:
    """`/controller_manager` and the io_and_status_controller's modes."""

    def __init__(self, active, on_switch, serve_services=True):
        self.participant = DomainParticipant(0)
        # Plain CDR (XCDR1), what ROS 2's middlewares exchange.
        cdr = Policy.DataRepresentation(use_cdrv0_representation=True)
        reliable = Policy.Reliability.Reliable(max_blocking_time=1_000_000_000)
        latched = Qos(reliable, Policy.Durability.TransientLocal, Policy.History.KeepLast(1), cdr)
        service = Qos(reliable, Policy.Durability.Volatile, Policy.History.KeepLast(10), cdr)
        p = self.participant
        self.robot_mode_writer = DataWriter(p, Topic(p, "rt/io_and_status_controller/robot_mode", RobotMode_), qos=latched)
        self.safety_mode_writer = DataWriter(
            p, Topic(p, "rt/io_and_status_controller/safety_mode", SafetyMode_), qos=latched
        )
        self.serve_services = serve_services
        if serve_services:
            self.open_services(p, service)
        self.on_switch = on_switch
        self.robot_mode = None
        self.state = {name: "active" for name in BROADCASTERS}
        self.state["io_and_status_controller"] = "active"
        for name in MOTION_CONTROLLERS:
            self.state[name] = "active" if name == active else "inactive"
        self.list_requests = 0
        self.switches = []

    def open_services(self, p, service):
        self.list_requests_reader = DataReader(
            p, Topic(p, "rq/controller_manager/list_controllersRequest", ListControllers_Request_), qos=service
        )
        self.list_replies = DataWriter(
            p, Topic(p, "rr/controller_manager/list_controllersReply", ListControllers_Response_), qos=service
        )
        self.switch_requests = DataReader(
            p, Topic(p, "rq/controller_manager/switch_controllerRequest", SwitchController_Request_), qos=service
        )
        self.switch_replies = DataWriter(
            p, Topic(p, "rr/controller_manager/switch_controllerReply", SwitchController_Response_), qos=service
        )

    def publish_modes(self, robot_mode, safety_mode):
        if robot_mode != self.robot_mode:
            self.robot_mode_writer.write(RobotMode_(mode=robot_mode))
            self.robot_mode = robot_mode
        self.safety_mode_writer.write(SafetyMode_(mode=safety_mode))

    def active_motion_controller(self):
        return next((n for n in MOTION_CONTROLLERS if self.state[n] == "active"), None)

    def claimed(self, name):
        if name in MOTION_CONTROLLERS:
            return [f"{j}/{MOTION_CONTROLLERS[name][1]}" for j in UR_JOINTS] if self.state[name] == "active" else []
        if name == "io_and_status_controller":
            return ["gpio/io_async_success", "speed_scaling/target_speed_fraction_cmd"]
        return []

    def states(self):
        return dict(self.state)

    def describe(self, name):
        kind = MOTION_CONTROLLERS.get(name, (BROADCASTERS.get(name, "ur_controllers/GPIOController"), None))[0]
        return ControllerState_(
            name=name,
            state=self.state[name],
            type=kind,
            is_async=False,
            update_rate=500,
            claimed_interfaces=self.claimed(name),
            required_command_interfaces=[],
            required_state_interfaces=[],
            is_chainable=False,
            is_chained=False,
            exported_state_interfaces=[],
            reference_interfaces=[],
            chain_connections=[],
        )

    def switch(self, request):
        """STRICT: all or nothing, as ros2_control's controller manager."""
        if request.strictness != STRICT:
            return False, f"this fake controller manager only switches STRICT, not {request.strictness}"
        for name in request.deactivate_controllers:
            if self.state.get(name) != "active":
                return False, f"cannot deactivate {name}: it is not active"
        for name in request.activate_controllers:
            if self.state.get(name) != "inactive":
                return False, f"cannot activate {name}: it is {self.state.get(name, 'not loaded')}"
        after = {n: s for n, s in self.state.items()}
        for name in request.deactivate_controllers:
            after[name] = "inactive"
        for name in request.activate_controllers:
            after[name] = "active"
        motion = [n for n in MOTION_CONTROLLERS if after[n] == "active"]
        if len(motion) > 1:
            return False, f"resource conflict: {motion} would claim the same joints"
        self.state = after
        self.on_switch(list(request.activate_controllers))
        return True, ""

    def list_controllers(self):
        """One list_controllers call: every loaded controller."""
        self.list_requests += 1
        return [self.describe(name) for name in self.state]

    def switch_controller(self, request):
        """One switch_controller call, recorded for the report."""
        ok, message = self.switch(request)
        self.switches.append(
            {
                "activate": list(request.activate_controllers),
                "deactivate": list(request.deactivate_controllers),
                "strictness": request.strictness,
                "ok": ok,
                "message": message,
            }
        )
        return ok, message

    def serve(self):
        """Answers what was asked since the last call (never blocks), when
        this participant serves the services."""
        if not self.serve_services:
            return
        for request in self.list_requests_reader.take(N=16):
            if isinstance(request, InvalidSample):
                continue  # a client went away (its writer's disposal)
            self.list_replies.write(
                ListControllers_Response_(client=request.client, seq=request.seq, controller=self.list_controllers())
            )
        for request in self.switch_requests.take(N=4):
            if isinstance(request, InvalidSample):
                continue
            ok, message = self.switch_controller(request)
            self.switch_replies.write(
                SwitchController_Response_(client=request.client, seq=request.seq, ok=ok, message=message)
            )
