from relayswarm.cli import main

main()
