"""One module per subcommand, each exposing `register(app, bench_app)`."""
