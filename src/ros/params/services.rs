//! The node's rcl_interfaces parameter services (`ros2 param list/get/describe/set`), answered
//! from the parameter declarations, so that `describe` gives each parameter's description and
//! accepted values (ros2-client's own services describe none).
//!
//! `set` changes a parameter declared `live` at once: the value must pass its rule and, with every
//! other parameter as it would then be, the node's own checks ([`SetCheck`]); the new set goes to
//! the node's loop ([`ParameterServices::new`]'s `changes`) and is announced on /parameter_events
//! as rclcpp does. A set that fails changes nothing; `set_parameters_atomically` changes all or
//! none. The other parameters are `read_only` in their descriptors: a set that would change one is
//! refused with the reason.

use futures::StreamExt;
use ros2_client::builtin_interfaces::Time as RosTime;
use ros2_client::parameters::raw;
use ros2_client::rcl_interfaces::{
    DescribeParametersRequest, DescribeParametersResponse, GetParameterTypesRequest,
    GetParameterTypesResponse, GetParametersRequest, GetParametersResponse, ListParametersRequest,
    ListParametersResponse, ListParametersResult, SetParametersAtomicallyResponse,
    SetParametersRequest, SetParametersResponse,
};
use ros2_client::{
    Context, Message, Name, Node, ParameterValue, Publisher, QosProfile, Server, ServiceMapping,
    ServiceTypeName,
};
use serde_yaml::Value;
use tokio::sync::mpsc::UnboundedSender;
use tracing::{info, warn};

use super::{spec, NodeParams, Rule, ValueProblem};

/// The node's checks of a whole parameter set that the declarations alone cannot make (those
/// against its model): `Err` says why the set is refused.
pub type SetCheck = Box<dyn Fn(&NodeParams) -> Result<(), String>>;

/// The six servers, on `<node fqn>/<service>` as rclcpp names them.
struct Servers {
    list: Server<ListParametersRequest, ListParametersResponse>,
    get: Server<GetParametersRequest, GetParametersResponse>,
    get_types: Server<GetParameterTypesRequest, GetParameterTypesResponse>,
    set: Server<SetParametersRequest, SetParametersResponse>,
    set_atomically: Server<SetParametersRequest, SetParametersAtomicallyResponse>,
    describe: Server<DescribeParametersRequest, DescribeParametersResponse>,
}

/// The parameters as they are now, and where a change goes.
struct ParameterState {
    fqn: String,
    params: NodeParams,
    check: SetCheck,
    changes: UnboundedSender<NodeParams>,
    events: Publisher<raw::ParameterEvent>,
}

/// The node's parameter services and the parameters they answer from.
pub struct ParameterServices {
    servers: Servers,
    state: ParameterState,
}

/// Why a parameter service could not be created.
#[derive(Debug, thiserror::Error)]
#[error("cannot create the parameter service {service}: {problem}")]
pub struct ParameterServicesError {
    service: String,
    problem: String,
}

fn server<Req: Message + Clone + 'static, Resp: Message + 'static>(
    node: &mut Node,
    fqn: &str,
    qos: &QosProfile,
    service: &str,
    type_name: &str,
) -> Result<Server<Req, Resp>, ParameterServicesError> {
    let error =
        |problem: String| ParameterServicesError { service: format!("{fqn}/{service}"), problem };
    let name = Name::new(fqn, service).map_err(|e| error(e.to_string()))?;
    node.create_server(
        ServiceMapping::Enhanced,
        &name,
        &ServiceTypeName::new("rcl_interfaces", type_name),
        qos.clone(),
        qos.clone(),
    )
    .map_err(|e| error(format!("{e:?}")))
}

impl ParameterServices {
    /// The servers of node `fqn`, with the services' QoS `qos`, answering from `params`; each
    /// accepted change is checked by `check`, sent on `changes` and published on
    /// /parameter_events.
    pub fn new(
        node: &mut Node,
        context: &Context,
        fqn: &str,
        qos: &QosProfile,
        params: NodeParams,
        check: SetCheck,
        changes: UnboundedSender<NodeParams>,
    ) -> Result<Self, ParameterServicesError> {
        let servers = Servers {
            list: server(node, fqn, qos, "list_parameters", "ListParameters")?,
            get: server(node, fqn, qos, "get_parameters", "GetParameters")?,
            get_types: server(node, fqn, qos, "get_parameter_types", "GetParameterTypes")?,
            set: server(node, fqn, qos, "set_parameters", "SetParameters")?,
            set_atomically: server(
                node,
                fqn,
                qos,
                "set_parameters_atomically",
                "SetParametersAtomically",
            )?,
            describe: server(node, fqn, qos, "describe_parameters", "DescribeParameters")?,
        };
        let events =
            node.create_publisher(&context.get_parameter_events_topic(), None).map_err(|e| {
                ParameterServicesError {
                    service: "/parameter_events".into(),
                    problem: format!("{e:?}"),
                }
            })?;
        let state = ParameterState { fqn: fqn.to_string(), params, check, changes, events };
        Ok(ParameterServices { servers, state })
    }

    /// Answers requests until the node stops.
    pub async fn serve(self) {
        let ParameterServices { servers: s, mut state } = self;
        let mut list = s.list.receive_request_stream();
        let mut get = s.get.receive_request_stream();
        let mut get_types = s.get_types.receive_request_stream();
        let mut set = s.set.receive_request_stream();
        let mut set_atomically = s.set_atomically.receive_request_stream();
        let mut describe = s.describe.receive_request_stream();
        loop {
            futures::select! {
                r = list.select_next_some() => if let Ok((id, req)) = r {
                    let result = ListParametersResult { names: state.list_names(&req.prefixes), prefixes: vec![] };
                    reply(s.list.async_send_response(id, ListParametersResponse { result }).await);
                },
                r = get.select_next_some() => if let Ok((id, req)) = r {
                    let values = req.names.iter().map(|n| state.value(n).into()).collect();
                    reply(s.get.async_send_response(id, GetParametersResponse { values }).await);
                },
                r = get_types.select_next_some() => if let Ok((id, req)) = r {
                    let values = req.names.iter().map(|n| ParameterValue::to_parameter_type_raw(&state.value(n))).collect();
                    reply(s.get_types.async_send_response(id, GetParameterTypesResponse { values }).await);
                },
                r = set.select_next_some() => if let Ok((id, req)) = r {
                    // one at a time, in order, as rclcpp's set_parameters does
                    let results = req.parameter.into_iter().map(|p| state.set(vec![p])).collect();
                    reply(s.set.async_send_response(id, SetParametersResponse { results }).await);
                },
                r = set_atomically.select_next_some() => if let Ok((id, req)) = r {
                    let result = state.set(req.parameter);
                    reply(s.set_atomically.async_send_response(id, SetParametersAtomicallyResponse { result }).await);
                },
                r = describe.select_next_some() => if let Ok((id, req)) = r {
                    let values = req.names.iter().map(|n| state.descriptor(n)).collect();
                    reply(s.describe.async_send_response(id, DescribeParametersResponse { values }).await);
                },
                complete => break,
            }
        }
    }
}

impl ParameterState {
    fn value(&self, name: &str) -> ParameterValue {
        self.params
            .to_ros_parameters()
            .into_iter()
            .find(|(n, _)| *n == name)
            .map_or(ParameterValue::NotSet, |(_, v)| v)
    }

    /// rclcpp's rule for names without dots: every name, or those equal to a prefix or under it.
    fn list_names(&self, prefixes: &[String]) -> Vec<String> {
        let wanted = |n: &str| {
            prefixes.is_empty()
                || prefixes.iter().any(|p| n == p || n.starts_with(&format!("{p}.")))
        };
        let names = self.params.to_ros_parameters().into_iter().map(|(n, _)| n);
        names.filter(|n| wanted(n)).map(str::to_string).collect()
    }

    /// Applies `asked` to the parameters, all or none, and reports it as one result.
    fn set(&mut self, asked: Vec<raw::Parameter>) -> raw::SetParametersResult {
        let checked = changed_params(&self.params, &asked)
            .and_then(|next| (self.check)(&next).map(|()| next));
        match checked {
            Ok(next) => {
                if next != self.params {
                    self.commit(next, asked);
                }
                raw::SetParametersResult { successful: true, reason: String::new() }
            }
            Err(reason) => raw::SetParametersResult { successful: false, reason },
        }
    }

    fn commit(&mut self, next: NodeParams, asked: Vec<raw::Parameter>) {
        let names: Vec<&str> = asked.iter().map(|p| p.name.as_str()).collect();
        info!("parameters set: {}", names.join(", "));
        self.params = next.clone();
        // the loop is gone only at shutdown, when no change matters any more
        let _ = self.changes.send(next);
        let event = raw::ParameterEvent {
            stamp: RosTime::now(),
            node: self.fqn.clone(),
            new_parameters: vec![],
            changed_parameters: asked,
            deleted_parameters: vec![],
        };
        if let Err(e) = self.events.publish(event) {
            warn!("/parameter_events: cannot publish: {e:?}");
        }
    }

    fn descriptor(&self, name: &str) -> raw::ParameterDescriptor {
        let r#type = ParameterValue::to_parameter_type_raw(&self.value(name));
        let Some(spec) = spec(name) else {
            return raw::ParameterDescriptor {
                name: name.into(),
                r#type,
                description: "not a parameter of this node".into(),
                additional_constraints: String::new(),
                read_only: true,
                dynamic_typing: false,
                floating_point_range: vec![],
                integer_range: vec![],
            };
        };
        let integer_range = match spec.rule {
            Rule::Integer { min, max } => {
                vec![raw::IntegerRange { from_value: min, to_value: max, step: 0 }]
            }
            _ => vec![],
        };
        raw::ParameterDescriptor {
            name: name.into(),
            r#type,
            description: spec.description.into(),
            additional_constraints: format!(
                "accepted: {}; {}",
                spec.rule.accepted(),
                if spec.live { "set changes it at once" } else { "read at start-up" }
            ),
            read_only: !spec.live,
            dynamic_typing: false,
            floating_point_range: vec![],
            integer_range,
        }
    }
}

fn reply<E: std::fmt::Debug>(sent: Result<(), E>) {
    if let Err(e) = sent {
        warn!("parameter service: cannot send a response: {e:?}");
    }
}

/// The parameters `current` would become with `asked` applied in order: each must name a
/// parameter and pass its rule, and one that is not live may only be set to its current value.
pub fn changed_params(
    current: &NodeParams,
    asked: &[raw::Parameter],
) -> Result<NodeParams, String> {
    let mut next = current.clone();
    for p in asked {
        let Some(spec) = spec(&p.name) else {
            return Err(format!("{} is not a parameter of this node", p.name));
        };
        let value = ParameterValue::from(p.value.clone());
        let now = next.to_ros_parameters().into_iter().find(|(n, _)| *n == p.name);
        if now.is_some_and(|(_, v)| v == value) {
            continue;
        }
        if !spec.live {
            return Err(format!(
                "{} is read at start-up (read_only); restart the node with -p {}:=... to change it",
                p.name, p.name
            ));
        }
        let yaml = yaml_of(&value).ok_or_else(|| {
            format!("{}: a {} is wanted, not {value:?}", p.name, spec.rule.ros_type())
        })?;
        next.set(&p.name, &yaml)
            .map_err(|ValueProblem(problem)| format!("{}: {problem}", p.name))?;
    }
    Ok(next)
}

/// A ROS parameter value as the YAML value a params file would hold.
fn yaml_of(v: &ParameterValue) -> Option<Value> {
    let seq = |items: Vec<Value>| Some(Value::Sequence(items));
    match v {
        ParameterValue::NotSet | ParameterValue::ByteArray(_) => None,
        ParameterValue::Boolean(b) => Some(Value::Bool(*b)),
        ParameterValue::Integer(i) => Some(Value::Number((*i).into())),
        ParameterValue::Double(d) => Some(Value::Number((*d).into())),
        ParameterValue::String(s) => Some(Value::String(s.clone())),
        ParameterValue::BooleanArray(a) => seq(a.iter().map(|b| Value::Bool(*b)).collect()),
        ParameterValue::IntegerArray(a) => {
            seq(a.iter().map(|i| Value::Number((*i).into())).collect())
        }
        ParameterValue::DoubleArray(a) => {
            seq(a.iter().map(|d| Value::Number((*d).into())).collect())
        }
        ParameterValue::StringArray(a) => seq(a.iter().map(|s| Value::String(s.clone())).collect()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn asked(name: &str, value: ParameterValue) -> raw::Parameter {
        ros2_client::Parameter { name: name.into(), value }.into()
    }

    #[test]
    fn a_live_parameter_changes_and_one_read_at_start_up_only_keeps_its_value() {
        let now = NodeParams::default();
        let next = changed_params(
            &now,
            &[
                asked("num_samples", ParameterValue::Integer(3)),
                asked("target_frame", ParameterValue::String("base_link".into())),
                asked("approach_direction", ParameterValue::DoubleArray(vec![0.0, 0.0, -1.0])),
                // its current value: accepted, as rclcpp accepts a set that changes nothing
                asked("queue_size", ParameterValue::Integer(now.queue_size as i64)),
            ],
        )
        .unwrap();
        assert_eq!(
            (next.num_samples, next.target_frame.as_str(), next.approach_direction),
            (3, "base_link", [0.0, 0.0, -1.0])
        );
        let refused =
            changed_params(&now, &[asked("queue_size", ParameterValue::Integer(3))]).unwrap_err();
        assert!(refused.contains("queue_size is read at start-up"), "{refused}");
    }

    #[test]
    fn bad_values_and_unknown_names_are_refused_with_the_reason() {
        let now = NodeParams::default();
        for (p, named) in [
            (asked("num_samples", ParameterValue::Integer(0)), "num_samples"),
            (asked("min_score", ParameterValue::String("high".into())), "min_score"),
            (asked("approach_direction", ParameterValue::DoubleArray(vec![1.0])), "approach"),
            (asked("rank", ParameterValue::NotSet), "rank"),
            (asked("no_such_thing", ParameterValue::Integer(1)), "not a parameter"),
        ] {
            let reason = changed_params(&now, std::slice::from_ref(&p)).unwrap_err();
            assert!(reason.contains(named), "{}: {reason}", p.name);
        }
    }

    #[test]
    fn only_live_parameters_are_writable_in_their_descriptors() {
        for spec in super::super::PARAMETERS {
            let live = ["num_samples", "min_score", "target_frame", "log_level", "sync_slop"];
            let read_at_start = ["model_path", "queue_size", "qos_depth", "decode_threads"];
            assert!(!live.contains(&spec.name) || spec.live, "{} should be live", spec.name);
            assert!(!read_at_start.contains(&spec.name) || !spec.live, "{} is not live", spec.name);
        }
    }
}
