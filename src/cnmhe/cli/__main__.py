from cnmhe.cli import app

app()
