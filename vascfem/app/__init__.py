"""The application: the `vascfem` command line and its subcommands, batch runs, the example vessel, the README generator."""
