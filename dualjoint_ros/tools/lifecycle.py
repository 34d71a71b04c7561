"""
lifecycle: drive managed nodes through their lifecycle services, like `ros2 lifecycle`.

ros2cli is not part of the virtual-environment set-up; this tool calls the same standard
services (lifecycle_msgs/srv/GetState, ChangeState, GetAvailableTransitions) that
`ros2 lifecycle` calls, so on a stock Jazzy install the two are interchangeable:

    python -m dualjoint_ros.tools.lifecycle nodes                  # ros2 lifecycle nodes
    python -m dualjoint_ros.tools.lifecycle get /joint_controller  # ros2 lifecycle get ...
    python -m dualjoint_ros.tools.lifecycle list /joint_controller # ros2 lifecycle list ...
    python -m dualjoint_ros.tools.lifecycle set /joint_controller activate
                                                                   # ros2 lifecycle set ...
    python -m dualjoint_ros.tools.lifecycle wait inactive /a /b    # (no ros2 equivalent)
    python -m dualjoint_ros.tools.lifecycle up /a /b               # configure, check, activate
    python -m dualjoint_ros.tools.lifecycle down /b /a [--keep]    # deactivate, shutdown

``set`` takes several nodes (applied in the order given) and exits 1 naming the node whose
transition failed or was not available; ``wait`` waits until every node named is reachable
and in the given state.  ``up`` waits for every node unconfigured, configures all, checks all
are inactive, then activates all, in the order given, stopping at the first failure; ``down``
deactivates every active node in the order given, then (unless ``--keep``) shuts every node
down, skipping a node that cannot be reached so that a half-started system still goes down.
"""

import argparse
import sys
import time

from lifecycle_msgs.msg import Transition
from lifecycle_msgs.srv import ChangeState, GetAvailableTransitions, GetState
import rclpy

__all__ = ['LifecycleClient', 'down', 'main', 'TRANSITIONS', 'up']

# The transitions a manager asks for, by the label `ros2 lifecycle set` takes.
TRANSITIONS = {
    'configure': Transition.TRANSITION_CONFIGURE,
    'cleanup': Transition.TRANSITION_CLEANUP,
    'activate': Transition.TRANSITION_ACTIVATE,
    'deactivate': Transition.TRANSITION_DEACTIVATE,
    'shutdown': None,  # one of three ids, by the state it starts from: sent by label
}


class LifecycleError(RuntimeError):
    """A node's lifecycle service did not answer or refused the transition."""


class LifecycleClient:
    """Calls of the lifecycle services of other nodes, made from one (spun here) node."""

    def __init__(self, node, spin=None, timeout=10.0):
        """
        Use node for the clients; while waiting call spin(seconds).

        spin lets the node's callbacks run: by default rclpy.spin_once on node; time.sleep
        when another thread spins it; an owner's own spin function otherwise.
        """
        self.node, self.timeout = node, timeout
        self._spin = spin or (lambda seconds: rclpy.spin_once(node, timeout_sec=seconds))
        self._clients = {}

    def nodes(self):
        """Return the fully qualified names of the nodes serving ~/get_state, sorted."""
        found = set()
        for name, types in self.node.get_service_names_and_types():
            if name.endswith('/get_state') and 'lifecycle_msgs/srv/GetState' in types:
                found.add(name[:-len('/get_state')])
        return sorted(found)

    def _client(self, node_name, srv_type, service):
        key = (node_name, service)
        if key not in self._clients:
            self._clients[key] = self.node.create_client(
                srv_type, f'{node_name.rstrip("/")}/{service}')
        return self._clients[key]

    def _call(self, node_name, srv_type, service, request, timeout=None):
        timeout = self.timeout if timeout is None else timeout
        client = self._client(node_name, srv_type, service)
        end = time.monotonic() + timeout
        try:
            while not client.service_is_ready():
                if time.monotonic() > end:
                    raise LifecycleError(f'{node_name}: no {service} service (is it running?)')
                self._spin(0.05)
            future = client.call_async(request)
            while not future.done():
                if time.monotonic() > end:
                    raise LifecycleError(f'{node_name}: {service} did not answer in {timeout} s')
                self._spin(0.05)
        except LifecycleError:
            # A node killed and restarted: a client matched to the dead server loses its
            # requests; a new client matches the new one.
            self.node.destroy_client(self._clients.pop((node_name, service)))
            raise
        return future.result()

    def get_state(self, node_name, timeout=None):
        """Return the label of node_name's current state."""
        return self._call(node_name, GetState, 'get_state', GetState.Request(),
                          timeout).current_state.label

    def available_transitions(self, node_name, timeout=None):
        """Return [(transition label, goal state label)] available from the current state."""
        reply = self._call(node_name, GetAvailableTransitions, 'get_available_transitions',
                           GetAvailableTransitions.Request(), timeout)
        return [(t.transition.label, t.goal_state.label) for t in reply.available_transitions]

    def change_state(self, node_name, label, timeout=None):
        """Ask node_name for the transition labelled label; True if it succeeded."""
        if label not in TRANSITIONS:
            raise LifecycleError(f'unknown transition {label!r}: one of {", ".join(TRANSITIONS)}')
        request = ChangeState.Request()
        if TRANSITIONS[label] is None:
            request.transition.label = label
        else:
            request.transition.id = TRANSITIONS[label]
        return self._call(node_name, ChangeState, 'change_state', request, timeout).success

    def wait_for_state(self, node_names, state, timeout):
        """Wait until every node is reachable and in state; return {node: state} at the end."""
        end = time.monotonic() + timeout
        states = {}
        while True:
            for name in node_names:
                try:
                    states[name] = self.get_state(
                        name, timeout=min(2.0, max(0.1, end - time.monotonic())))
                except LifecycleError:
                    states[name] = 'unreachable'
            if all(value == state for value in states.values()) or time.monotonic() > end:
                return states
            self._spin(0.1)


def up(client, node_names, timeout, say=print, before_activate=None):
    """
    Configure all, check all inactive, activate all; return True if every step held.

    before_activate(), if given, runs once all are inactive, before the first activation
    (for a caller that must see the nodes' publishers matched first).
    """
    for state, transition in (('unconfigured', 'configure'), ('inactive', 'activate')):
        states = client.wait_for_state(node_names, state, timeout)
        if any(value != state for value in states.values()):
            say(f'not all {state}: {states}')
            return False
        if transition == 'activate' and before_activate is not None:
            before_activate()
        for name in node_names:
            if not client.change_state(name, transition):
                say(f'{name}: {transition} failed (now {client.get_state(name)})')
                return False
            say(f'{name}: {transition}d')
    return True


def down(client, node_names, keep=False, say=print):
    """Deactivate the active nodes in order, then shut all down; True if nothing failed."""
    states = {}
    for name in node_names:
        try:
            states[name] = client.get_state(name, timeout=3.0)
        except LifecycleError as error:
            say(f'{name}: skipped ({error})')
    ok = True
    for name, state in states.items():
        if state == 'active':
            ok &= client.change_state(name, 'deactivate')
            say(f'{name}: deactivated')
    if not keep:
        for name in states:
            if client.get_state(name) in ('unconfigured', 'inactive', 'active'):
                ok &= client.change_state(name, 'shutdown')
                say(f'{name}: shut down')
    return ok


def _parser():
    parser = argparse.ArgumentParser(prog='lifecycle', description=__doc__.split('\n\n')[0])
    commands = parser.add_subparsers(dest='command', required=True)
    commands.add_parser('nodes', help='list the managed nodes')
    get = commands.add_parser('get', help='print the state of each node')
    get.add_argument('nodes', nargs='+')
    listing = commands.add_parser('list', help='print the available transitions of a node')
    listing.add_argument('node')
    change = commands.add_parser('set', help='trigger a transition on each node, in order')
    change.add_argument('nodes', nargs='+', metavar='NODE')
    change.add_argument('transition', choices=sorted(TRANSITIONS))
    wait = commands.add_parser('wait', help='wait until each node is in a state')
    wait.add_argument('state')
    wait.add_argument('nodes', nargs='+')
    bring_up = commands.add_parser('up', help='configure all, check, activate all, in order')
    bring_up.add_argument('nodes', nargs='+')
    take_down = commands.add_parser('down', help='deactivate all in order, then shut down')
    take_down.add_argument('nodes', nargs='+')
    take_down.add_argument('--keep', action='store_true', help='deactivate only')
    for sub in (get, listing, change, wait, bring_up, take_down):
        sub.add_argument('--timeout', type=float, default=10.0, help='s per node (default 10)')
    return parser


def main(argv=None):
    """Run the lifecycle command line tool; exit code 1 when a transition fails."""
    args = _parser().parse_args(sys.argv[1:] if argv is None else argv)
    rclpy.init()
    node = rclpy.create_node('lifecycle_tool')
    client = LifecycleClient(node, timeout=getattr(args, 'timeout', 10.0))
    code = 0
    try:
        if args.command == 'nodes':
            found, end = [], time.monotonic() + 1.5  # discovery: the graph fills in
            while time.monotonic() < end:
                rclpy.spin_once(node, timeout_sec=0.1)
                found = client.nodes()
            for name in found:
                print(name)
        elif args.command == 'get':
            for name in args.nodes:
                print(f'{name}: {client.get_state(name)}')
        elif args.command == 'list':
            start = client.get_state(args.node)
            for label, goal in client.available_transitions(args.node):
                print(f'- {label}: {start} -> {goal}')
        elif args.command == 'set':
            for name in args.nodes:
                if client.change_state(name, args.transition):
                    print(f'{name}: {args.transition}: transitioning successful '
                          f'({client.get_state(name)})')
                else:
                    print(f'{name}: {args.transition}: transition failed '
                          f'(now {client.get_state(name)})', file=sys.stderr)
                    code = 1
                    break
        elif args.command == 'wait':
            states = client.wait_for_state(args.nodes, args.state, args.timeout)
            for name, state in states.items():
                print(f'{name}: {state}')
            code = 0 if all(value == args.state for value in states.values()) else 1
        elif args.command == 'up':
            code = 0 if up(client, args.nodes, args.timeout) else 1
        elif args.command == 'down':
            code = 0 if down(client, args.nodes, args.keep) else 1
    except LifecycleError as error:
        print(f'lifecycle: {error}', file=sys.stderr)
        code = 1
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return code


if __name__ == '__main__':
    sys.exit(main())
