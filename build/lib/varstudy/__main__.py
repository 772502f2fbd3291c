from varstudy.cli import main

main()
