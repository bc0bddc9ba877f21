"""Managed bring-up of the loop nodes: rclpy's lifecycle state machine around a node's body.

A `LoopNode` (controller_node, observer_node) declares its parameters when it is made, and
builds everything else in its ``configure()`` (the model, the kernels, which are checked
against it, publishers, subscriptions, timers, diagnostics).  The transitions:

- **configure** (unconfigured → inactive): ``configure()``; a ``BackhoeError`` (or any
  other error) fails it with one logged line and what it built is destroyed again;
- **activate** (inactive → active): the node starts commanding or estimating
  (``self.active``), then its ``activate()`` hook;
- **deactivate** (active → inactive): it stops (hook ``deactivate()``); its inputs are still
  read, so it can be activated again at once;
- **cleanup** (inactive → unconfigured): everything ``configure()`` made is destroyed;
- **shutdown** (any → finalized): deactivate and clean up; the process runs on (as an
  rclcpp node's does) until it is stopped.

``lifecycle: autostart`` (the default) runs configure and activate in the constructor, so
``ros2 run backhoe_dob controller_node`` starts commanding as it always did and a bad value
still ends it with one line (exit 2); ``lifecycle: managed`` leaves it unconfigured, waiting
for ``~/change_state`` (``ros2 lifecycle set``, ``backhoe-dob run --managed``, the launch
file).  rclpy's LifecycleNode serves the lifecycle services through ``node.services``, so
every executor kind serves them (the lean one in its cold waits, at most 10 ms late).
"""
from __future__ import annotations

from typing import Callable

from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.lifecycle import LifecycleNode, LifecycleState, TransitionCallbackReturn

from ..core.errors import BackhoeError

__all__ = ['LoopNode', 'TransitionCallbackReturn']

SUCCESS, FAILURE = TransitionCallbackReturn.SUCCESS, TransitionCallbackReturn.FAILURE
#: The node's entity lists what ``configure()`` fills and ``cleanup`` empties again.
_ENTITIES = (('publishers', 'destroy_publisher'), ('subscriptions', 'destroy_subscription'),
             ('timers', 'destroy_timer'), ('clients', 'destroy_client'),
             ('services', 'destroy_service'), ('guards', 'destroy_guard_condition'))


class LoopNode(LifecycleNode):
    """A loop node under rclpy's lifecycle state machine (see the module's text).

    Subclasses declare ``self.params`` (`NodeParameters`) in ``__init__``, build the rest in
    ``configure()``, and call `start` last.  ``self.active`` says whether to command.
    """

    def __init__(self, node_name: str) -> None:
        super().__init__(node_name)
        self.active = False
        self.configured = False
        self.config_error: BaseException | None = None
        self._autostart = False  # configuring from the constructor: errors are raised
        self._built: list[tuple[str, object]] = []
        # rclpy raises out of the executor for a transition the current state does not
        # have (a raw ``ros2 service call``): the node would die; refuse it instead
        srv = self._service_change_state
        srv.callback = self._refusing(srv.callback)

    def _refusing(self, change_state: Callable) -> Callable:
        def call(request, response):
            try:
                return change_state(request, response)
            except _rclpy.RCLError:
                t = request.transition
                self.get_logger().warning(
                    f'refused transition {t.label or t.id}: not one of the '
                    f'{self._state_machine.current_state[1]} state\'s')
                response.success = False
                return response
        return call

    # -- what a node gives ------------------------------------------------------------------
    def configure(self) -> None:
        """Build the node's body from ``self.params.config`` (raise BackhoeError if bad)."""
        raise NotImplementedError

    def activate(self) -> None:
        """After the node became active."""

    def deactivate(self) -> None:
        """After the node stopped being active."""

    def when_configured(self, callback: Callable) -> Callable:
        """`callback` (a parameter change's), run only while the body exists: an
        unconfigured node's configure reads the changed values itself."""
        def call(*args):
            if self.configured:
                callback(*args)
        return call

    def start(self) -> None:
        """The end of the constructor: ``autostart`` configures and activates (raising the
        configuration's error, as before lifecycles), ``managed`` waits."""
        if self.params.config.values['lifecycle'] == 'managed':
            self.get_logger().info(
                f'lifecycle managed: unconfigured; waiting for configure and activate '
                f'(ros2 lifecycle set {self.get_fully_qualified_name()} configure)')
            return
        self._autostart = True
        try:
            for trigger in (self.trigger_configure, self.trigger_activate):
                if trigger() != SUCCESS:
                    raise self.config_error or BackhoeError(
                        f'{self.get_name()}: {trigger.__name__[8:]} failed')
        finally:
            self._autostart = False

    # -- the transitions ----------------------------------------------------------------
    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        before = {name: set(map(id, getattr(self, name))) for name, _ in _ENTITIES}
        self.config_error = None
        try:
            self.configure()
        except Exception as exc:  # noqa: BLE001 - rclpy would swallow it without a word
            self.config_error = exc
            lines = exc.lines() if isinstance(exc, BackhoeError) else \
                [f'{type(exc).__name__}: {" ".join(str(exc).split())}']
            for line in lines if not self._autostart else ():  # (raised: said by run_node)
                self.get_logger().error(f'configure failed: {line}')
            self._built = self._new_entities(before)
            self._destroy_built()
            return FAILURE
        self._built = self._new_entities(before)
        self.configured = True
        if not self._autostart:
            self.get_logger().info('configured (inactive: not publishing until activate)')
        return SUCCESS

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        self.active = True
        self.activate()
        if not self._autostart:
            self.get_logger().info('active')
        return SUCCESS

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        self.active = False
        self.deactivate()
        self.get_logger().info('inactive: holding (not publishing)')
        return SUCCESS

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._destroy_built()
        self.get_logger().info('cleaned up: unconfigured')
        return SUCCESS

    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        if self.active:
            self.active = False
            self.deactivate()
        self._destroy_built()
        self.get_logger().info('finalized: stop the process to end it')
        return SUCCESS

    def on_error(self, state: LifecycleState) -> TransitionCallbackReturn:
        self.active = False
        self._destroy_built()
        return SUCCESS  # back to unconfigured

    # -- what configure made ------------------------------------------------------------
    def _new_entities(self, before: dict[str, set[int]]) -> list[tuple[str, object]]:
        return [(destroy, e) for name, destroy in _ENTITIES for e in getattr(self, name)
                if id(e) not in before[name]]

    def _destroy_built(self) -> None:
        built, self._built = self._built, []
        self.configured = False
        for destroy, entity in reversed(built):
            getattr(self, destroy)(entity)
