<html><body>not a robot</body></html>
