"""One module per `actseg` subcommand; see actseg.client.cli."""
