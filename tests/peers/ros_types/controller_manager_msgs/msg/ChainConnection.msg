# The reference interfaces a chained controller exports to another.
string name
string[] reference_interfaces
