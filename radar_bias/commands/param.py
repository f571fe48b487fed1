"""``radar-bias param get|set|list NODE [NAME] [VALUE]`` — a node's parameters over rclpy's
parameter services (``ros2 param`` is not part of the wheels used here).

``get`` prints the value, ``set`` parses VALUE as YAML (``5``, ``0.5``, ``true``,
``least-squares``, ``[a, b]``) and converts it to the parameter's current type (an integer
for a double parameter becomes a double), then prints whether the node accepted it and, if
not, the node's reason. ``list`` prints every parameter name with its description. Exit
code 0 on success, 1 when the node rejects or does not answer within ``--timeout``.
"""
from __future__ import annotations

import sys


def add_parser(subparsers):
    p = subparsers.add_parser("param", help="get or set a parameter of a running node")
    p.add_argument("action", choices=("get", "set", "list"))
    p.add_argument("node", help="node name, e.g. estimator or /estimator")
    p.add_argument("name", nargs="?", default=None)
    p.add_argument("value", nargs="?", default=None)
    p.add_argument("--timeout", type=float, default=10.0, help="seconds to wait for the node")
    p.set_defaults(func=run)
    return p


def _value_of(pv):
    """rcl_interfaces/ParameterValue -> Python value."""
    from rclpy.parameter import parameter_value_to_python
    return parameter_value_to_python(pv)


def _convert(text: str, current_type: int):
    """Parse ``text`` (YAML) and coerce it to the current ParameterType."""
    import yaml
    from rcl_interfaces.msg import ParameterType as T
    value = yaml.safe_load(text) if text is not None else None
    if current_type == T.PARAMETER_DOUBLE and isinstance(value, int) and not isinstance(value, bool):
        return float(value)
    if current_type == T.PARAMETER_STRING and not isinstance(value, str):
        return text
    if current_type == T.PARAMETER_DOUBLE_ARRAY and isinstance(value, list):
        return [float(v) for v in value]
    if current_type == T.PARAMETER_STRING_ARRAY and isinstance(value, list):
        return [str(v) for v in value]
    return value


class ParamClient:
    """Synchronous wrapper over a node's get/set/describe/list parameter services."""

    def __init__(self, node, target: str, timeout: float):
        from rcl_interfaces.srv import DescribeParameters, GetParameters, ListParameters, SetParameters
        self.node, self.timeout = node, timeout
        base = target if target.startswith("/") else "/" + target
        self.clients = {
            "get": node.create_client(GetParameters, f"{base}/get_parameters"),
            "set": node.create_client(SetParameters, f"{base}/set_parameters"),
            "describe": node.create_client(DescribeParameters, f"{base}/describe_parameters"),
            "list": node.create_client(ListParameters, f"{base}/list_parameters"),
        }
        self.types = {"get": GetParameters, "set": SetParameters, "describe": DescribeParameters,
                      "list": ListParameters}

    def call(self, kind, **fields):
        import rclpy
        client = self.clients[kind]
        if not client.wait_for_service(timeout_sec=self.timeout):
            raise TimeoutError(f"no {client.srv_name} service within {self.timeout} s")
        future = client.call_async(self.types[kind].Request(**fields))
        rclpy.spin_until_future_complete(self.node, future, timeout_sec=self.timeout)
        if not future.done():
            raise TimeoutError(f"{client.srv_name} did not answer within {self.timeout} s")
        return future.result()

    def get(self, name):
        res = self.call("get", names=[name])
        if not res.values:
            raise KeyError(name)
        return res.values[0]

    def set(self, name, value):
        from rclpy.parameter import Parameter
        res = self.call("set", parameters=[Parameter(name, value=value).to_parameter_msg()])
        return res.results[0]


def run(args) -> int:
    import rclpy
    from rcl_interfaces.msg import ParameterType
    rclpy.init(args=None)
    node = rclpy.create_node("radar_bias_param_client")
    try:
        client = ParamClient(node, args.node, args.timeout)
        if args.action == "list":
            names = list(client.call("list").result.names)
            descs = client.call("describe", names=names).descriptors
            for n, d in sorted(zip(names, descs), key=lambda x: x[0]):
                ro = " (read-only)" if d.read_only else ""
                print(f"{n}: {d.description}{ro}")
            return 0
        if not args.name:
            print("param: NAME is required", file=sys.stderr)
            return 2
        current = client.get(args.name)
        if current.type == ParameterType.PARAMETER_NOT_SET:
            print(f"param: {args.node} has no parameter {args.name}", file=sys.stderr)
            return 1
        if args.action == "get":
            print(_value_of(current))
            return 0
        if args.value is None:
            print("param: VALUE is required for set", file=sys.stderr)
            return 2
        value = _convert(args.value, current.type)
        result = client.set(args.name, value)
        if result.successful:
            print(f"set {args.node} {args.name} = {value!r}")
            return 0
        print(f"rejected: {result.reason}", file=sys.stderr)
        return 1
    except (TimeoutError, KeyError) as exc:
        print(f"param: {exc}", file=sys.stderr)
        return 1
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
