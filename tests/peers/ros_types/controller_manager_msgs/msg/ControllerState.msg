# One loaded controller, as list_controllers reports it (Jazzy layout, the
# one server/src/ros/msgs.rs decodes under the ros-jazzy feature).
string name
string state
string type
bool is_async
uint16 update_rate
string[] claimed_interfaces
string[] required_command_interfaces
string[] required_state_interfaces
bool is_chainable
bool is_chained
string[] exported_state_interfaces
string[] reference_interfaces
ChainConnection[] chain_connections
