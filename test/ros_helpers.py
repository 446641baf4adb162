"""Helpers for tests that start the real node: isolation, bounded waits, cleanup."""

import contextlib
import os
import signal
import subprocess
import sys
import threading
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
# the caller's domain, read before any test sets os.environ (ros_context does): on a shared machine it wins
CALLER_DOMAIN = os.environ.get("ROS_DOMAIN_ID") or None


def isolated_env(domain):
    """Environment for this test run's ROS graph: own domain, localhost-only discovery."""
    env = os.environ.copy()
    env["ROS_DOMAIN_ID"] = str(domain)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env.pop("ROS_LOCALHOST_ONLY", None)
    # asks for UDP only, but with LOCALHOST discovery rmw_fastrtps sets up its own transports (UDPv4 on 127.0.0.1
    # and shared memory) and this does not apply: node and client both map /dev/shm/fastrtps_* (measured)
    env["FASTDDS_BUILTIN_TRANSPORTS"] = "UDPv4"
    env["PYTHONPATH"] = ROOT + os.pathsep + env.get("PYTHONPATH", "")
    env["PYTHONUNBUFFERED"] = "1"
    return env


@contextlib.contextmanager
def ros_context(env):
    """Provide an rclpy initialised in this process on ``env``'s isolated graph."""
    for k in ("ROS_DOMAIN_ID", "ROS_AUTOMATIC_DISCOVERY_RANGE", "FASTDDS_BUILTIN_TRANSPORTS"):
        os.environ[k] = env[k]
    import rclpy
    rclpy.init()
    try:
        yield rclpy
    finally:
        rclpy.shutdown()


def pick_domain(offset=0, caller=None):
    """Return the domain of this test run: ``ROS_DOMAIN_ID`` if the caller set one, else one of our own.

    Parameters
    ----------
    offset : int
        Our own pick for a second module of the same run (ignored when the caller set a domain:
        the modules then run one after the other on the caller's domain).
    caller : str, optional
        The caller's ``ROS_DOMAIN_ID`` (default: as it was when this module was imported).
    """
    caller = CALLER_DOMAIN if caller is None else caller
    if caller not in (None, ""):
        return int(caller)
    return 1 + (os.getpid() * 7 + offset) % 100


def children(pid):
    """Return the ids of a process's direct children."""
    out = []
    try:
        tasks = os.listdir(f"/proc/{pid}/task")
    except OSError:
        return out
    for task in tasks:
        try:
            with open(f"/proc/{pid}/task/{task}/children") as f:
                out += [int(p) for p in f.read().split()]
        except OSError:
            pass
    return out


def alive(pid):
    """Say whether a process exists and is not a zombie."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


def rss_mb(pid):
    """Return the resident memory of a process (MB; 0 when gone)."""
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return 0.0


class NodeProcess:
    """The real bayes_cad_node as a subprocess; always stopped by stop(), with its solver process.

    ``ROS_HOME`` defaults to ``log_dir`` (rcl logs and a default recording stay in the test's
    directory); ``hide`` lists modules the node must run without (e.g. ``tf2_msgs``).
    """

    def __init__(self, env, log_dir, params=None, name="node", node_name=None, namespace=None, hide=(),
                 env_extra=None, preexec_fn=None):
        code = (f"import sys; sys.modules.update(dict.fromkeys({list(hide)!r})); "
                "import runpy; runpy.run_module('bayes_cad_ros.ros.node', run_name='__main__')")
        args = [sys.executable, "-c", code, "--ros-args"]
        if node_name:
            args += ["-r", f"__node:={node_name}"]
        if namespace:
            args += ["-r", f"__ns:={namespace}"]
        for k, v in (params or {}).items():
            args += ["-p", f"{k}:={v}" if v != "" else f"{k}:=''"]
        env = dict(env)
        env.setdefault("ROS_HOME", str(log_dir))
        env.update(env_extra or {})
        self.out = open(os.path.join(log_dir, f"{name}.log"), "w")
        self.proc = subprocess.Popen(args, env=env, stdout=self.out, stderr=subprocess.STDOUT, cwd=ROOT,
                                     preexec_fn=preexec_fn)
        self.log_path = self.out.name
        self._children = set()

    def worker_pids(self):
        """Return the node's child processes now (the solver process)."""
        kids = children(self.proc.pid)
        self._children.update(kids)
        return kids

    def log(self):
        """Return the node's output so far."""
        if not self.out.closed:
            self.out.flush()
        with open(self.log_path) as f:
            return f.read()

    def stop(self, sig=signal.SIGINT, timeout=15.0):
        """Signal, wait (bounded), kill if needed, and kill a solver process left behind; returns the exit status."""
        if self.proc.poll() is None:
            self.worker_pids()
            self.proc.send_signal(sig)
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5)
        for pid in self._children:
            if alive(pid):
                try:
                    os.kill(pid, signal.SIGKILL)
                except OSError:
                    pass
        if not self.out.closed:
            self.out.close()
        return self.proc.returncode


class Client:
    """A test-side rclpy node spinning in a background thread."""

    def __init__(self, node_name="bayes_cad_node", namespace=""):
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
        from sensor_msgs.msg import JointState
        from std_srvs.srv import Trigger
        self.rclpy = rclpy
        self.node = rclpy.create_node(f"test_client_{os.getpid()}_{int(time.time() * 1000) % 100000}")
        self.qos_latched = QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL,
                                      reliability=ReliabilityPolicy.RELIABLE)
        ns = namespace.rstrip("/")
        self.pub_contacts = self.node.create_publisher(JointState, f"{ns}/contacts" if ns else "contacts", 1000)
        self.pub_joints = self.node.create_publisher(JointState, f"{ns}/joint_states" if ns else "joint_states", 1000)
        self.srv = {n: self.node.create_client(Trigger, f"{ns}/{node_name}/{n}")
                    for n in ("solve", "clear_measurements", "status")}
        self.node_name = node_name
        self.executor = SingleThreadedExecutor()
        self.executor.add_node(self.node)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._thread.start()

    def _spin(self):
        while not self._stop.is_set():
            self.executor.spin_once(timeout_sec=0.05)

    def wait_for_services(self, timeout=20.0):
        """Bounded wait until the node's services are discovered."""
        end = time.time() + timeout
        for c in self.srv.values():
            if not c.wait_for_service(timeout_sec=max(0.1, end - time.time())):
                return False
        return True

    def call(self, name, timeout=120.0):
        """Call a Trigger service; returns the response (or raises TimeoutError)."""
        from std_srvs.srv import Trigger
        fut = self.srv[name].call_async(Trigger.Request())
        end = time.time() + timeout
        while not fut.done():
            if time.time() > end:
                raise TimeoutError(f"service {name} did not answer within {timeout} s")
            time.sleep(0.01)
        return fut.result()

    def subscribe(self, msg_type, topic, latched=True, depth=10):
        """Collect messages of a topic into a list.

        ``depth``: the reader's history (keep last) when not latched; a burst of more messages than that,
        arriving faster than this client's executor takes them, loses the oldest.
        """
        box = []
        qos = self.qos_latched if latched else depth
        self.node.create_subscription(msg_type, topic, box.append, qos)
        return box

    def wait_for(self, predicate, timeout=20.0, period=0.02):
        """Bounded wait for a condition."""
        end = time.time() + timeout
        while time.time() < end:
            if predicate():
                return True
            time.sleep(period)
        return predicate()

    def wait_for_subscribers(self, publisher, n=1, timeout=20.0):
        """Bounded wait until a publisher has matched subscribers (discovery)."""
        return self.wait_for(lambda: publisher.get_subscription_count() >= n, timeout)

    def set_parameters(self, timeout=10.0, **values):
        """Set the node's parameters (``solver__ga__nc1`` for ``solver.ga.nc1``); returns the SetParametersResults."""
        from rclpy.parameter import Parameter
        from rcl_interfaces.srv import SetParameters
        if not hasattr(self, "_set_params"):
            self._set_params = self.node.create_client(SetParameters, self.srv["solve"].srv_name[:-len("solve")]
                                                       + "set_parameters")
            assert self._set_params.wait_for_service(timeout_sec=timeout)
        req = SetParameters.Request(parameters=[Parameter(k.replace("__", "."), value=v).to_parameter_msg()
                                                for k, v in values.items()])
        fut = self._set_params.call_async(req)
        assert self.wait_for(fut.done, timeout)
        return fut.result().results

    def close(self):
        """Stop spinning and destroy the node."""
        self._stop.set()
        self._thread.join(5)
        self.executor.shutdown()
        self.node.destroy_node()


@contextlib.contextmanager
def running_node(env, log_dir, params, namespace=None, log_tail=3000, **kwargs):
    """Start the node and a client in its namespace; yield (proc, client) once both inputs are matched.

    Bounded waits (20 s) for the node's services and for it to subscribe to the client's contacts and
    joint_states writers; the client is closed and the node stopped (exit status 0; on failure the log's
    last ``log_tail`` characters, or all of it for None) afterwards.
    """
    proc = NodeProcess(env, log_dir, params, namespace=namespace, **kwargs)
    client = Client(namespace=namespace or "")
    try:
        assert client.wait_for_services(20), proc.log()
        assert client.wait_for_subscribers(client.pub_contacts, timeout=20)
        assert client.wait_for_subscribers(client.pub_joints, timeout=20)
        yield proc, client
    finally:
        client.close()
        assert proc.stop() == 0, proc.log()[-log_tail:] if log_tail else proc.log()


def contact_msg(contact, with_readings=True):
    """Return a JointState contact message."""
    from bayes_cad_ros.ros.conversions import sec_to_stamp
    from sensor_msgs.msg import JointState
    m = JointState()
    m.header.stamp = sec_to_stamp(contact.stamp)
    m.header.frame_id = contact.face
    if with_readings:
        m.name = list(contact.joint_names)
        m.position = [float(v) for v in contact.positions]
    return m


def joint_msg(names, positions, t):
    """Return a JointState joint-state message at time t."""
    from bayes_cad_ros.ros.conversions import sec_to_stamp
    from sensor_msgs.msg import JointState
    m = JointState()
    m.header.stamp = sec_to_stamp(t)
    m.name = list(names)
    m.position = [float(v) for v in positions]
    return m
