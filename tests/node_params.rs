//! `ros2 param list/get/set` against the node: its rcl_interfaces parameter services, called from a
//! ros2-client service client on the node's domain.

mod node_support;

use std::time::Duration;

use futures::FutureExt;
use grasp_pose_gen::ros::graph::context::dds_context;
use grasp_pose_gen::ros::graph::qos::service_qos;
use node_support::start_node;
use ros2_client::rcl_interfaces::{
    DescribeParametersRequest, DescribeParametersResponse, GetParametersRequest,
    GetParametersResponse, ListParametersRequest, ListParametersResponse, SetParametersRequest,
    SetParametersResponse,
};
use ros2_client::{
    Client, Message, Name, Node, NodeName, NodeOptions, ParameterValue, ServiceMapping,
    ServiceTypeName,
};

/// A client of the node's rcl_interfaces service `service` (type `type_name`), as `ros2 param` makes it.
fn service_client<Req: Message + Clone + 'static, Resp: Message + 'static>(
    node: &mut Node,
    target: &str,
    service: &str,
    type_name: &str,
) -> Client<Req, Resp> {
    node.create_client::<Req, Resp>(
        ServiceMapping::Enhanced,
        &Name::new(target, service).unwrap(),
        &ServiceTypeName::new("rcl_interfaces", type_name),
        service_qos(),
        service_qos(),
    )
    .unwrap()
}

async fn with_timeout<T>(what: &str, f: impl std::future::Future<Output = T>) -> T {
    tokio::time::timeout(Duration::from_secs(20), f)
        .await
        .unwrap_or_else(|_| panic!("{what} timed out"))
}

#[test]
fn parameters_are_listed_read_and_protected() {
    let node = start_node(
        180,
        &[
            "-r",
            "__ns:=/robot",
            "-p",
            "num_samples:=7",
            "-p",
            "mano_betas:=[0,0,0,0,0,0,0,0,0,0.25]",
        ],
    );
    let context = dds_context(180, true).unwrap();
    let mut client_node = context
        .new_node(
            NodeName::new("/", "param_client").unwrap(),
            NodeOptions::new().enable_rosout(false).start_parameter_services(false),
        )
        .unwrap();
    let target = "/robot/grasp_pose_gen";
    let list = service_client::<ListParametersRequest, ListParametersResponse>(
        &mut client_node,
        target,
        "list_parameters",
        "ListParameters",
    );
    let get = service_client::<GetParametersRequest, GetParametersResponse>(
        &mut client_node,
        target,
        "get_parameters",
        "GetParameters",
    );
    let set = service_client::<SetParametersRequest, SetParametersResponse>(
        &mut client_node,
        target,
        "set_parameters",
        "SetParameters",
    );
    let describe = service_client::<DescribeParametersRequest, DescribeParametersResponse>(
        &mut client_node,
        target,
        "describe_parameters",
        "DescribeParameters",
    );
    let spinner = client_node.spinner().unwrap();
    let rt = tokio::runtime::Builder::new_current_thread().enable_all().build().unwrap();
    let spin = spinner.spin().fuse();
    let checks = async {
        with_timeout("discovery", async {
            list.wait_for_service(&client_node).await;
            get.wait_for_service(&client_node).await;
            set.wait_for_service(&client_node).await;
            describe.wait_for_service(&client_node).await;
        })
        .await;
        let names = with_timeout(
            "list",
            list.async_call_service(ListParametersRequest { prefixes: vec![], depth: 0 }),
        )
        .await
        .unwrap()
        .result
        .names;
        for n in grasp_pose_gen::ros::params::PARAMETERS.iter().map(|p| p.name) {
            assert!(names.iter().any(|x| x == n), "{n} not listed: {names:?}");
        }
        let names = vec![
            "num_samples".to_string(),
            "mano_betas".into(),
            "input_convention".into(),
            "no_such".into(),
        ];
        let values: Vec<ParameterValue> =
            with_timeout("get", get.async_call_service(GetParametersRequest { names }))
                .await
                .unwrap()
                .values
                .into_iter()
                .map(ParameterValue::from)
                .collect();
        assert_eq!(values[0], ParameterValue::Integer(7));
        assert_eq!(
            values[1],
            ParameterValue::DoubleArray(vec![0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.25])
        );
        assert_eq!(values[2], ParameterValue::String("opengl".into()));
        assert_eq!(values[3], ParameterValue::NotSet);
        // `ros2 param set`: a live parameter changes, one read at start-up is refused, in order
        let change = |name: &str, value| ros2_client::Parameter { name: name.into(), value }.into();
        let result = with_timeout(
            "set",
            set.async_call_service(SetParametersRequest {
                parameter: vec![
                    change("num_samples", ParameterValue::Integer(3)),
                    change("queue_size", ParameterValue::Integer(3)),
                ],
            }),
        )
        .await
        .unwrap()
        .results;
        assert!(result[0].successful, "{}", result[0].reason);
        assert!(!result[1].successful, "a change of queue_size at run time was accepted");
        assert!(result[1].reason.contains("start-up"), "{}", result[1].reason);
        // `ros2 param describe`: the declaration's description and range, read-only
        let names = vec!["num_samples".to_string(), "input_convention".into()];
        let described = with_timeout(
            "describe",
            describe.async_call_service(DescribeParametersRequest { names }),
        )
        .await
        .unwrap()
        .values;
        let spec = grasp_pose_gen::ros::params::spec("num_samples").unwrap();
        assert_eq!(described[0].description, spec.description);
        assert!(!described[0].read_only, "num_samples is live");
        assert!(described[1].read_only, "input_convention is read at start-up");
        assert_eq!(
            (described[0].integer_range[0].from_value, described[0].integer_range[0].to_value),
            (1, 1024)
        );
        assert!(
            described[1].additional_constraints.contains("opengl | optical"),
            "{}",
            described[1].additional_constraints
        );
    };
    rt.block_on(async {
        futures::pin_mut!(spin, checks);
        futures::select! {
            _ = spin => panic!("the client's spinner stopped"),
            _ = checks.fuse() => {}
        }
    });
    let c = node.stop();
    assert_eq!(c.published, 0);
}
