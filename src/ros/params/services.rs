//! The node's rcl_interfaces parameter services (`ros2 param list/get/describe/set`), answered
//! from the parameter declarations, so that `describe` gives each parameter's description and
//! accepted values (ros2-client's own services describe none). Parameters are read at start-up:
//! `set` is refused unless it would change nothing.

use futures::StreamExt;
use ros2_client::parameters::raw;
use ros2_client::rcl_interfaces::{
    DescribeParametersRequest, DescribeParametersResponse, GetParameterTypesRequest,
    GetParameterTypesResponse, GetParametersRequest, GetParametersResponse, ListParametersRequest,
    ListParametersResponse, ListParametersResult, SetParametersAtomicallyResponse,
    SetParametersRequest, SetParametersResponse,
};
use ros2_client::{
    Message, Name, Node, ParameterValue, QosProfile, Server, ServiceMapping, ServiceTypeName,
};
use tracing::warn;

use super::{spec, Rule};

/// The six servers, on `<node fqn>/<service>` as rclcpp names them.
pub struct ParameterServices {
    list: Server<ListParametersRequest, ListParametersResponse>,
    get: Server<GetParametersRequest, GetParametersResponse>,
    get_types: Server<GetParameterTypesRequest, GetParameterTypesResponse>,
    set: Server<SetParametersRequest, SetParametersResponse>,
    set_atomically: Server<SetParametersRequest, SetParametersAtomicallyResponse>,
    describe: Server<DescribeParametersRequest, DescribeParametersResponse>,
    /// Every parameter's value, in declaration order.
    values: Vec<(&'static str, ParameterValue)>,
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
    /// The servers of node `fqn`, with the services' QoS `qos`, answering from `values`.
    pub fn new(
        node: &mut Node,
        fqn: &str,
        qos: &QosProfile,
        values: Vec<(&'static str, ParameterValue)>,
    ) -> Result<Self, ParameterServicesError> {
        Ok(Self {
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
            values,
        })
    }

    /// Answers requests until the node stops.
    pub async fn serve(self) {
        let mut list = self.list.receive_request_stream();
        let mut get = self.get.receive_request_stream();
        let mut get_types = self.get_types.receive_request_stream();
        let mut set = self.set.receive_request_stream();
        let mut set_atomically = self.set_atomically.receive_request_stream();
        let mut describe = self.describe.receive_request_stream();
        loop {
            futures::select! {
                r = list.select_next_some() => if let Ok((id, req)) = r {
                    let result = ListParametersResult { names: self.list_names(&req.prefixes), prefixes: vec![] };
                    reply(self.list.async_send_response(id, ListParametersResponse { result }).await);
                },
                r = get.select_next_some() => if let Ok((id, req)) = r {
                    let values = req.names.iter().map(|n| self.value(n).into()).collect();
                    reply(self.get.async_send_response(id, GetParametersResponse { values }).await);
                },
                r = get_types.select_next_some() => if let Ok((id, req)) = r {
                    let values = req.names.iter().map(|n| ParameterValue::to_parameter_type_raw(&self.value(n))).collect();
                    reply(self.get_types.async_send_response(id, GetParameterTypesResponse { values }).await);
                },
                r = set.select_next_some() => if let Ok((id, req)) = r {
                    let results = req.parameter.into_iter().map(|p| self.refuse_change(p)).collect();
                    reply(self.set.async_send_response(id, SetParametersResponse { results }).await);
                },
                r = set_atomically.select_next_some() => if let Ok((id, req)) = r {
                    let refused = req.parameter.into_iter().map(|p| self.refuse_change(p)).find(|r| !r.successful);
                    let result = refused.unwrap_or(raw::SetParametersResult { successful: true, reason: String::new() });
                    reply(self.set_atomically.async_send_response(id, SetParametersAtomicallyResponse { result }).await);
                },
                r = describe.select_next_some() => if let Ok((id, req)) = r {
                    let values = req.names.iter().map(|n| self.descriptor(n)).collect();
                    reply(self.describe.async_send_response(id, DescribeParametersResponse { values }).await);
                },
                complete => break,
            }
        }
    }

    fn value(&self, name: &str) -> ParameterValue {
        self.values
            .iter()
            .find(|(n, _)| *n == name)
            .map_or(ParameterValue::NotSet, |(_, v)| v.clone())
    }

    /// rclcpp's rule for names without dots: every name, or those equal to a prefix or under it.
    fn list_names(&self, prefixes: &[String]) -> Vec<String> {
        let wanted = |n: &str| {
            prefixes.is_empty()
                || prefixes.iter().any(|p| n == p || n.starts_with(&format!("{p}.")))
        };
        self.values.iter().map(|(n, _)| *n).filter(|n| wanted(n)).map(str::to_string).collect()
    }

    fn refuse_change(&self, p: raw::Parameter) -> raw::SetParametersResult {
        let asked = ParameterValue::from(p.value);
        let (successful, reason) = match self.values.iter().find(|(n, _)| *n == p.name) {
            Some((_, now)) if *now == asked => (true, String::new()),
            Some(_) => (
                false,
                format!(
                    "{} is read at start-up; restart the node with -p {}:=... to change it",
                    p.name, p.name
                ),
            ),
            None => (false, format!("{} is not a parameter of this node", p.name)),
        };
        raw::SetParametersResult { successful, reason }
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
            additional_constraints: format!("accepted: {}; read at start-up", spec.rule.accepted()),
            read_only: true,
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
