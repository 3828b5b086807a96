//! The node's subscriptions, publishers and service clients, with the
//! QoS of each (the driver's: reliable, and transient-local for the
//! latched robot state).

use anyhow::{Result, anyhow};
use ros2_client::dds::rustdds::Topic;
use ros2_client::qos::{Durability, History, QosProfile, WhenFull};
use ros2_client::{Client, MessageTypeName, Name, Node, Publisher, ServiceTypeName, Subscription};
use serde::de::DeserializeOwned;
use tandem_shared::robot::workcell::Workcell;

use crate::ros::msgs::{
    Bool, Float64, Float64MultiArray, JointState, ListControllersRequest, ListControllersResponse, MarkerArray,
    PointStamped, RobotMode, RosType, SafetyMode, StringMessage, SwitchControllerRequest, SwitchControllerResponse,
    WrenchStamped,
};
use crate::ros::{RosConfig, command_order};

use super::ControlOptions;

/// The node's subscriptions and publishers.
pub(super) struct Endpoints {
    pub(super) joint_states: Subscription<JointState>,
    pub(super) wrench: Subscription<WrenchStamped>,
    pub(super) speed_scaling: Subscription<Float64>,
    pub(super) program_running: Subscription<Bool>,
    pub(super) robot_mode: Subscription<RobotMode>,
    pub(super) safety_mode: Subscription<SafetyMode>,
    /// One per camera, in the cell's camera order.
    pub(super) wrists: Vec<Subscription<PointStamped>>,
    /// `None` with `--no-control`.
    pub(super) commands: Option<Publisher<Float64MultiArray>>,
    /// The controller manager's services; `None` with `--no-control`.
    pub(super) list_controllers: Option<Client<ListControllersRequest, ListControllersResponse>>,
    pub(super) switch_controller: Option<Client<SwitchControllerRequest, SwitchControllerResponse>>,
    /// Command slot → Tandem's joint index.
    pub(super) command_order: [usize; 6],
    pub(super) intentions: Publisher<StringMessage>,
    pub(super) markers: Publisher<MarkerArray>,
}

impl Endpoints {
    pub(super) fn new(
        node: &mut Node,
        config: &RosConfig,
        cell: &Workcell,
        control: Option<&ControlOptions>,
    ) -> Result<Endpoints> {
        let topics = &config.topics;
        // Sensor streams: the newest samples matter, and a late one must
        // never hold up the next. Best effort matches reliable writers too.
        let sensor = QosProfile::subscription_default().history(History::KeepLast { depth: 16 });
        // Outputs: reliable (what ros2_control's and RViz's subscriptions
        // ask for), the newest only, and a full window fails at once.
        let output = QosProfile::publisher_default()
            .reliability_reliable(WhenFull::Fail)
            .history(History::KeepLast { depth: 1 });
        // The driver's state: published on change, reliable and
        // transient-local, so a late subscriber still hears the current one.
        let latched = QosProfile::publisher_default()
            .reliability_reliable(WhenFull::Fail)
            .durability(Durability::TransientLocal)
            .history(History::KeepLast { depth: 1 });
        // Services: ROS 2's default (reliable, volatile, the last 10).
        let service = QosProfile::publisher_default().history(History::KeepLast { depth: 10 });
        let (list_controllers, switch_controller) = match control {
            Some(options) => {
                let list = client(node, config, "list_controllers", "ListControllers", &service, config.rmw)?;
                let switch = if options.switch_controller {
                    Some(client(node, config, "switch_controller", "SwitchController", &service, config.rmw)?)
                } else {
                    None
                };
                (Some(list), switch)
            }
            None => (None, None),
        };
        let wrists = cell
            .camera
            .iter()
            .map(|c| subscribe(node, &topics.wrist_of(&c.name), &sensor))
            .collect::<Result<Vec<_>>>()?;
        Ok(Endpoints {
            joint_states: subscribe(node, &topics.joint_states, &sensor)?,
            wrench: subscribe(node, &topics.wrench, &sensor)?,
            speed_scaling: subscribe(node, &topics.speed_scaling, &sensor)?,
            program_running: subscribe(node, &topics.robot_program_running, &latched)?,
            robot_mode: subscribe(node, &topics.robot_mode, &latched)?,
            safety_mode: subscribe(node, &topics.safety_mode, &latched)?,
            wrists,
            commands: match control {
                Some(_) => Some(advertise(node, &config.command_topic(), &output)?),
                None => None,
            },
            list_controllers,
            switch_controller,
            command_order: command_order(&config.command_joints)?,
            intentions: advertise(node, &topics.intentions, &output)?,
            markers: advertise(node, &topics.markers, &output)?,
        })
    }
}

pub(super) fn topic<T: RosType>(node: &mut Node, name: &str, qos: &QosProfile) -> Result<Topic> {
    let parsed = Name::parse(name).map_err(|e| anyhow!("topic {name:?} is not a valid ROS 2 name: {e:?}"))?;
    node.create_topic(&parsed, MessageTypeName::new(T::PACKAGE, T::NAME), qos)
        .map_err(|e| anyhow!("topic {name}: {e:?}"))
}

pub(super) fn subscribe<T: RosType + DeserializeOwned + 'static>(
    node: &mut Node,
    name: &str,
    qos: &QosProfile,
) -> Result<Subscription<T>> {
    let topic = topic::<T>(node, name, qos)?;
    node.create_subscription(&topic, Some(qos.clone())).map_err(|e| anyhow!("subscribing to {name}: {e:?}"))
}

pub(super) fn client<Req, Resp>(
    node: &mut Node,
    config: &RosConfig,
    service: &str,
    kind: &str,
    qos: &QosProfile,
    rmw: crate::ros::Rmw,
) -> Result<Client<Req, Resp>>
where
    Req: ros2_client::Message + Clone + 'static,
    Resp: ros2_client::Message + 'static,
{
    let name = config.controller_manager_service(service);
    let parsed = Name::parse(&name).map_err(|e| anyhow!("service {name:?} is not a valid ROS 2 name: {e:?}"))?;
    let kind = ServiceTypeName::new("controller_manager_msgs", kind);
    node.create_client(rmw.service_mapping(), &parsed, &kind, qos.clone(), qos.clone())
        .map_err(|e| anyhow!("a client of {name}: {e:?}"))
}

pub(super) fn advertise<T: RosType + serde::Serialize>(
    node: &mut Node,
    name: &str,
    qos: &QosProfile,
) -> Result<Publisher<T>> {
    let topic = topic::<T>(node, name, qos)?;
    node.create_publisher(&topic, Some(qos.clone())).map_err(|e| anyhow!("publishing on {name}: {e:?}"))
}
